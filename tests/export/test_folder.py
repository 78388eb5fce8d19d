"""The generate/edit output folder (`export/folder.py`, `Motions.save`): no silent overwrite, a
merged `index.json`, checks before anything is written."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from tcat2m_jax.export.folder import bundle_files, check_output_dir, merge_index
from tcat2m_jax.pipeline import Motions


def _motions(texts: list[str], seed: int = 0) -> Motions:
    rng = np.random.default_rng(seed)
    b, t = len(texts), 8
    joints = np.cumsum(rng.normal(scale=0.01, size=(b, t, 22, 3)), axis=1).astype(np.float32)
    return Motions(texts=texts, lengths=np.full(b, t, np.int32),
                   features=rng.normal(size=(b, t, 263)).astype(np.float32), joints=joints,
                   codes=np.zeros((b, 2, 6), np.int32), fps=20.0, skeleton="humanml3d")


def test_save_refuses_to_overwrite_and_leaves_the_files(tmp_path):
    first = _motions(["a person walks"], seed=0)
    first.save(tmp_path, render=False)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(FileExistsError, match=r"sample00_a_person_walks.npy exists \(and 2 more\)"
                       r"; pass --overwrite"):
        _motions(["a person walks"], seed=1).save(tmp_path, render=False)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    _motions(["a person walks"], seed=1).save(tmp_path, render=False, overwrite=True)
    saved = np.load(tmp_path / "sample00_a_person_walks.npy")
    np.testing.assert_array_equal(saved, _motions(["a person walks"], seed=1).features[0])


def test_index_is_merged_not_replaced(tmp_path):
    _motions(["a person walks", "a person jumps"]).save(tmp_path, render=False, bvh=False)
    _motions(["a person waves"]).save(tmp_path, render=False, bvh=False, prefix="edit")
    _motions(["a person walks"], seed=3).save(tmp_path, render=False, bvh=False, overwrite=True)
    index = json.loads((tmp_path / "index.json").read_text())
    assert sorted(os.path.basename(e["features"]) for e in index) == [
        "edit00_a_person_waves.npy", "sample00_a_person_walks.npy",
        "sample01_a_person_jumps.npy"]


def test_damaged_index_is_refused_before_anything_is_written(tmp_path):
    (tmp_path / "index.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"index.json: not valid JSON"):
        _motions(["a person walks"]).save(tmp_path, render=False)
    assert [p.name for p in tmp_path.iterdir()] == ["index.json"]
    with pytest.raises(ValueError, match="expected a JSON list"):
        (tmp_path / "index.json").write_text('{"a": 1}')
        merge_index(tmp_path, [])


def test_output_folder_that_is_a_file_or_read_only(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError, match=r"out .*file: exists and is not a directory"):
        _motions(["walk"]).save(tmp_path / "file", render=False)
    with pytest.raises(NotADirectoryError, match=r"file is not a directory"):
        check_output_dir(tmp_path / "file" / "sub")
    monkeypatch.setattr(os, "access", lambda path, mode: False)  # as for a non-root user
    with pytest.raises(PermissionError, match=r"is not writable"):
        check_output_dir(tmp_path / "new" / "deeper")


def test_bundle_files_are_those_save_writes(tmp_path):
    texts = ["a person walks!", "", "a person walks!"]
    _motions(texts).save(tmp_path, render=False)
    written = sorted(p for p in tmp_path.iterdir() if p.name != "index.json")
    assert sorted(bundle_files(tmp_path, texts, render=False)) == written
