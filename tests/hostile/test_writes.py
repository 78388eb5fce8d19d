"""Hostile cases for everything that writes (`tcat2m_jax/fs.py` and its callers): no write
through a symlink, nothing outside the output folder, no silent replacement of a user's data.

Each case plants what a hostile user (or an earlier accident) would leave in an output folder,
runs the real CLI command or Python API, and checks that the file outside stays as it was and
that the message names the thing. No model is loaded: `Motions` are built from arrays.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest

from tcat2m_jax import cli, fs
from tcat2m_jax.pipeline import Motions

SECRET = b"precious: must never change\n"


def _motions(texts, seed=0) -> Motions:
    rng = np.random.default_rng(seed)
    b, t = len(texts), 8
    joints = np.cumsum(rng.normal(scale=0.01, size=(b, t, 22, 3)), axis=1).astype(np.float32)
    return Motions(texts=list(texts), lengths=np.full(b, t, np.int32),
                   features=rng.normal(size=(b, t, 263)).astype(np.float32), joints=joints,
                   codes=np.zeros((b, 2, 6), np.int32), fps=20.0, skeleton="humanml3d")


@pytest.fixture
def victim(tmp_path):
    """A file outside every output folder that a planted symlink points at."""
    path = tmp_path / "elsewhere" / "victim.txt"
    path.parent.mkdir()
    path.write_bytes(SECRET)
    return path


def _untouched(victim) -> None:
    assert victim.read_bytes() == SECRET
    assert not victim.is_symlink()


def _run(argv, capsys) -> tuple[int, str]:
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


# ---------------------------------------------------------------------------------------------
# symlinks planted in an output folder


@pytest.mark.parametrize("planted", ["index.json.tmp", ".index.json.tmp", "index.json.lock"])
def test_save_never_follows_a_planted_temporary_name(tmp_path, victim, planted):
    out = tmp_path / "out"
    out.mkdir()
    (out / planted).symlink_to(victim)
    _motions(["a person walks"]).save(out, render=False)
    _untouched(victim)
    assert json.loads((out / "index.json").read_text())[0]["text"] == "a person walks"
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp") and not p.is_symlink()]


def test_save_refuses_a_symlinked_output_file_and_replaces_it_only_when_asked(tmp_path, victim):
    out = tmp_path / "out"
    out.mkdir()
    (out / "sample00_a_person_walks.npy").symlink_to(victim)
    with pytest.raises(FileExistsError, match="sample00_a_person_walks.npy exists; pass "
                                              "--overwrite"):
        _motions(["a person walks"]).save(out, render=False, bvh=False)
    _untouched(victim)
    _motions(["a person walks"]).save(out, render=False, bvh=False, overwrite=True)
    _untouched(victim)
    link = out / "sample00_a_person_walks.npy"
    assert not link.is_symlink() and np.load(link).shape == (8, 263)


def test_a_dangling_symlink_counts_as_a_file_that_exists(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    target = tmp_path / "not_yet" / "made.npy"
    (out / "sample00_a_person_walks_joints.npy").symlink_to(target)
    with pytest.raises(FileExistsError, match="sample00_a_person_walks_joints.npy exists"):
        _motions(["a person walks"]).save(out, render=False, bvh=False)
    assert not target.parent.exists()


def test_a_symlinked_index_is_refused_not_read_or_replaced(tmp_path, victim):
    out = tmp_path / "out"
    out.mkdir()
    (out / "index.json").symlink_to(victim)
    with pytest.raises(ValueError, match=r"index.json: is a symlink; refusing to read or "
                                         r"replace it"):
        _motions(["a person walks"]).save(out, render=False, overwrite=True)
    _untouched(victim)
    assert sorted(p.name for p in out.iterdir()) == ["index.json"]  # nothing written


@pytest.mark.parametrize("prefix", ["../../x_", "../x", "a/b", "/tmp/x", ".hidden", "x\x00y",
                                    "..\\x"])
def test_a_prefix_that_leaves_the_folder_is_refused(tmp_path, prefix):
    out = tmp_path / "deep" / "out"
    with pytest.raises(ValueError, match="prefix .*: expected a plain file-name prefix"):
        _motions(["a person walks"]).save(out, render=False, prefix=prefix)
    assert sorted(p.name for p in tmp_path.rglob("*")) == []  # not even OUT was made


def test_the_output_folder_may_itself_be_a_symlink(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "out").symlink_to(real)  # the user's own choice of folder
    _motions(["a person walks"]).save(tmp_path / "out", render=False, bvh=False)
    assert (real / "sample00_a_person_walks.npy").is_file()


def test_a_folder_inside_the_output_that_is_a_symlink_is_refused(tmp_path, victim):
    out = tmp_path / "out"
    out.mkdir()
    (out / "sub").symlink_to(victim.parent, target_is_directory=True)
    with pytest.raises(ValueError, match=r"sub is a symlink; refusing to write through it"):
        fs.inside(out, "sub/frame_0000.obj")
    with pytest.raises(FileExistsError, match="is a symlink; refusing to write through it"):
        fs.make_dir(out / "sub")
    from tcat2m_jax.export.folder import check_outputs

    with pytest.raises(ValueError, match="sub is a symlink"):
        check_outputs([out / "sub" / "frame_0000.obj"], overwrite=True, root=out)
    _untouched(victim)


@pytest.mark.parametrize("rel", ["../x", "/abs", "a/../../b", "", "x\x00"])
def test_inside_refuses_names_that_leave_the_root(tmp_path, rel):
    with pytest.raises(ValueError, match="output"):
        fs.inside(tmp_path, rel)


def test_render_overwrite_replaces_a_symlink_never_its_target(tmp_path, victim, capsys):
    joints = tmp_path / "j.npy"
    np.save(joints, np.cumsum(np.full((6, 22, 3), 0.01, np.float32), axis=0))
    out = tmp_path / "anim.gif"
    out.symlink_to(victim)
    rc, err = _run(["render", joints, "--out", out, "--size", "32"], capsys)
    assert rc == 2 and f"--out {out}: exists; pass --overwrite" in err
    rc, err = _run(["render", joints, "--out", out, "--size", "32", "--overwrite"], capsys)
    assert rc == 0, err
    _untouched(victim)
    assert not out.is_symlink() and out.read_bytes()[:3] == b"GIF"


def _captions(root):
    texts = root / "texts"
    texts.mkdir(parents=True)
    for i, verb in enumerate(["walk", "run", "walk", "jump"]):
        (texts / f"{i:06d}.txt").write_text(f"a person {verb}s.#a/DET person/NOUN {verb}/VERB"
                                            "#0.0#0.0\n")


def test_data_categories_overwrite_replaces_a_symlink_never_its_target(tmp_path, victim,
                                                                       capsys):
    _captions(tmp_path / "data")
    out = tmp_path / "cats.json"
    out.symlink_to(victim)
    argv = ["data", "categories", "--data", tmp_path / "data", "--out", out,
            "--num-categories", "2"]
    rc, err = _run(argv, capsys)
    assert rc == 2 and "exists; pass --overwrite" in err
    rc, err = _run([*argv, "--overwrite"], capsys)
    assert rc == 0, err
    _untouched(victim)
    assert not out.is_symlink() and "walk" in out.read_text()


def test_export_overwrite_replaces_symlinks_never_their_targets(tmp_path, victim, capsys):
    motion = tmp_path / "m.npy"
    np.save(motion, np.cumsum(np.full((6, 22, 3), 0.01, np.float32), axis=0))
    out = tmp_path / "exp"
    out.mkdir()
    (out / "m_joints.npy").symlink_to(victim)
    (out / "m.json").symlink_to(victim)
    argv = ["export", motion, "--to", "npy,json", "--out", out]
    rc, err = _run(argv, capsys)
    assert rc == 2 and "m_joints.npy exists (and 1 more); pass --overwrite" in err
    rc, err = _run([*argv, "--overwrite"], capsys)
    assert rc == 0, err
    _untouched(victim)
    assert np.load(out / "m_joints.npy").shape == (6, 22, 3)


# ---------------------------------------------------------------------------------------------
# the writes themselves


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    with pytest.raises(RuntimeError, match="disk"), fs.replacing(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk gone")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_written_files_get_the_usual_permissions_not_the_temporary_ones(tmp_path):
    path = fs.write_text(tmp_path / "a.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask


def test_save_npy_writes_exactly_the_name_given(tmp_path):
    fs.save_npy(tmp_path / "features", np.zeros(3))  # np.save would add .npy
    assert sorted(p.name for p in tmp_path.iterdir()) == ["features"]


def test_a_directory_at_the_name_is_refused(tmp_path):
    (tmp_path / "a.json").mkdir()
    with pytest.raises(IsADirectoryError, match="a.json: is a directory"):
        fs.write_text(tmp_path / "a.json", "x")


# ---------------------------------------------------------------------------------------------
# no silent replacement of a user's data


def test_data_synth_over_an_earlier_synthetic_dataset_is_refused(tmp_path, capsys):
    out = tmp_path / "synth"
    out.mkdir()
    (out / "synth_categories.json").write_text('{"000000": "walk"}\n')  # an earlier one
    (out / "train.txt").write_text("000000\n")
    rc, err = _run(["data", "synth", "--out", out, "--clips-per-category", "1"], capsys)
    assert rc == 2
    assert f"out_dir: '{out}' holds a synthetic dataset already; pass --overwrite" in err
    assert (out / "train.txt").read_text() == "000000\n"


def test_data_synth_into_a_symlinked_layout_folder_is_refused(tmp_path, victim):
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    out = tmp_path / "synth"
    out.mkdir()
    (out / "synth_categories.json").write_text("{}\n")
    (out / "texts").symlink_to(victim.parent, target_is_directory=True)
    with pytest.raises(ValueError, match="texts is a symlink; refusing to write through it"):
        write_synthetic_dataset(out, clips_per_category=1, categories=("walk",), overwrite=True)
    _untouched(victim)


def test_eval_out_over_an_existing_file_is_refused_before_anything_runs(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    (tmp_path / "data").mkdir()
    out = tmp_path / "metrics.json"
    out.write_text('{"fid": 0.1}')
    rc, err = _run(["eval", "--run", tmp_path / "run", "--data", tmp_path / "data",
                    "--evaluator-run", tmp_path / "run", "--out", out], capsys)
    assert rc == 2 and f"--out {out}: exists; pass --overwrite to replace it" in err
    assert out.read_text() == '{"fid": 0.1}'


def test_eval_write_json_refuses_unless_overwrite(tmp_path, victim):
    from tcat2m_jax.eval.run_eval import write_json

    out = tmp_path / "m.json"
    out.symlink_to(victim)
    with pytest.raises(FileExistsError, match="m.json: exists; pass --overwrite"):
        write_json({"fid": 1.0}, out)
    write_json({"fid": 1.0}, out, overwrite=True)
    _untouched(victim)
    assert json.loads(out.read_text()) == {"fid": 1.0}


def _bvh_folder(tmp_path, shared_data, names):
    from tcat2m_jax.export.bvh import write_bvh

    src = tmp_path / "mocap"
    src.mkdir(exist_ok=True)
    joints = np.load(shared_data / "humanml3d" / "new_joints" / "000000.npy")[:60]
    for name in names:
        write_bvh(joints, src / f"{name}.bvh")
    return src


def test_data_from_bvh_into_an_existing_dataset_is_refused_then_replaced_whole(
        tmp_path, shared_data, capsys):
    data = tmp_path / "data"
    src = _bvh_folder(tmp_path, shared_data, ["walk", "run"])
    rc, err = _run(["data", "from-bvh", src, "--out", data], capsys)
    assert rc == 0, err
    mean = (data / "Mean.npy").read_bytes()
    for f in src.iterdir():
        f.unlink()
    src = _bvh_folder(tmp_path, shared_data, ["jump"])
    rc, err = _run(["data", "from-bvh", src, "--out", data], capsys)
    assert rc == 2 and f"--out {data}: not empty (a dataset already?); pass --overwrite" in err
    assert (data / "Mean.npy").read_bytes() == mean
    assert sorted(p.stem for p in (data / "new_joints").iterdir()) == ["run", "walk"]
    rc, err = _run(["data", "from-bvh", src, "--out", data, "--overwrite"], capsys)
    assert rc == 0, err
    for sub in ("new_joints", "new_joint_vecs"):  # the old motions do not stay behind
        assert sorted(p.stem for p in (data / sub).iterdir()) == ["jump"]
    assert (data / "train.txt").read_text() == "jump\n"


def test_from_bvh_skips_a_caption_that_is_not_a_regular_file(tmp_path, shared_data):
    from tcat2m_jax.data.bvh_dataset import bvh_folder_to_dataset

    src = _bvh_folder(tmp_path, shared_data, ["walk", "fifo"])
    os.mkfifo(src / "fifo.txt")  # read forever before: now refused without blocking
    report = bvh_folder_to_dataset(src, tmp_path / "data")
    assert report["clips"] == 1
    assert "fifo.txt: not a regular file" in report["skipped"]["fifo.bvh"]


def test_a_fifo_planted_at_an_output_name_is_replaced_not_opened(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / "sample00_a_person_walks.npy")  # opening it to write would block forever
    with pytest.raises(FileExistsError, match="sample00_a_person_walks.npy exists"):
        _motions(["a person walks"]).save(out, render=False, bvh=False)
    _motions(["a person walks"]).save(out, render=False, bvh=False, overwrite=True)
    assert stat.S_ISREG((out / "sample00_a_person_walks.npy").stat().st_mode)


def test_a_directory_planted_at_an_output_name_is_refused_even_with_overwrite(tmp_path):
    out = tmp_path / "out"
    (out / "sample00_a_person_walks.npy").mkdir(parents=True)
    with pytest.raises(IsADirectoryError, match="sample00_a_person_walks.npy is a directory"):
        _motions(["a person walks"]).save(out, render=False, bvh=False, overwrite=True)


def test_a_symlinked_mesh_folder_is_refused_before_anything_is_written(tmp_path, victim):
    from tcat2m_jax.export.folder import check_bundle

    out = tmp_path / "out"
    out.mkdir()
    (out / "sample00_a_person_walks_mesh").symlink_to(victim.parent, target_is_directory=True)
    with pytest.raises(ValueError, match="sample00_a_person_walks_mesh is a symlink"):
        check_bundle(out, ["a person walks"], overwrite=True, formats=("npy", "mesh"))
    assert sorted(p.name for p in victim.parent.iterdir()) == ["victim.txt"]


# ---------------------------------------------------------------------------------------------
# the rule itself: every writer goes through tcat2m_jax/fs.py

PACKAGE = Path(__file__).resolve().parents[2] / "tcat2m_jax"
# Path writes, numpy saves, open() for writing, a PIL image saved to anything but `replacing`'s
# temporary, shutil copies.
RAW_WRITES = re.compile(r"(?<!fs)\.write_(text|bytes)\(|\bnp\.savez?\(|\bopen\([^)]*['\"][wax]"
                        r"|\b(image|img|images\[0\])\.save\((?!tmp\b)|\bshutil\.copy")
# file -> why its raw writes are safe (each names what it writes).
ALLOWED = {
    "fs.py": "the safe writer itself",
    "store/text_cache.py": "shards written inside its own fresh mkdtemp folder, then renamed",
    "store/shipped.py": ".sha256 written inside its own fresh mkdtemp folder, then renamed",
    "train/logging.py": "appends to the run's own metrics.jsonl (opened once, 'a')",
    "serve/service.py": "np.save into an in-memory buffer for a download",
}


def raw_writes(root: Path = PACKAGE) -> list[str]:
    found = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel in ALLOWED:
            continue
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if RAW_WRITES.search(line) and not line.lstrip().startswith("#"):
                found.append(f"{rel}:{number}: {line.strip()}")
    return found


def test_every_writer_goes_through_fs():
    assert raw_writes() == []


def test_the_writer_rule_can_fail(tmp_path):
    (tmp_path / "bad.py").write_text("from pathlib import Path\nPath('x').write_text('y')\n"
                                     "import numpy as np\nnp.save('a.npy', 0)\n"
                                     "image.save(out)\nfs.write_text(p, 'ok')\n")
    assert raw_writes(tmp_path) == ["bad.py:2: Path('x').write_text('y')",
                                    "bad.py:4: np.save('a.npy', 0)", "bad.py:5: image.save(out)"]
