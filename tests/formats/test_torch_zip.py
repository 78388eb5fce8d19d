"""Tests of `tcat2m_jax.formats.torch_zip`: torch's formats read without torch, and nothing else.

Fixtures tests/fixtures/torch/*: written by torch 2.13.0 (tests/fixtures/make_torch_fixtures.py);
`*_expected.npz` hold torch's own view of the same tensors (`.numpy()` of `torch.load` /
`torch.jit.load(...).state_dict()`).
"""

from __future__ import annotations

import collections
import os
import pickle
import zipfile

import ml_dtypes
import numpy as np
import pytest

from tcat2m_jax.formats.state_dict import load_state_dict
from tcat2m_jax.formats.torch_zip import (
    CheckpointError,
    Namespace,
    read_torch_file,
    torchscript_tensors,
    write_torch_file,
)
from tests.conftest import ROOT

FIXTURES = ROOT / "tests" / "fixtures" / "torch"


def test_reads_what_torch_save_wrote():
    obj = read_torch_file(FIXTURES / "tensors.tar")
    with np.load(FIXTURES / "tensors_expected.npz") as f:
        expected = {k: f[k] for k in f.files}
    state = obj["state"]
    assert isinstance(state, collections.OrderedDict)
    assert list(state) == list(expected)
    for name, want in expected.items():
        got = state[name]
        assert got.shape == want.shape, name
        if name == "bfloat16":
            assert got.dtype == ml_dtypes.bfloat16
            got = got.astype(np.float32)
        else:
            assert got.dtype == want.dtype, name
        np.testing.assert_array_equal(got, want, err_msg=name)
    # Bookkeeping entries: the argparse options as a plain dict, ints, nested containers.
    assert dict(obj["opt"]) == {"name": "demo", "n_layers": 2, "lr": 2e-4, "share_weight": True}
    assert obj["opt"].type_name == "argparse.Namespace"
    assert (obj["ep"], obj["total_it"]) == (12, 3400)
    assert obj["nested"] == [1, 2.5, "three", None, (True, False)]


def test_reads_a_torchscript_archive():
    tensors = torchscript_tensors(read_torch_file(FIXTURES / "script.pt"))
    with np.load(FIXTURES / "script_expected.npz") as f:
        expected = {k: f[k] for k in f.files}
    # Every state_dict entry, plus the plain tensor attributes a module keeps (`mask`).
    assert set(tensors) == set(expected) | {"blocks.0.mask", "blocks.1.mask"}
    for name, want in expected.items():
        np.testing.assert_array_equal(tensors[name].astype(want.dtype), want, err_msg=name)
    assert tensors["fp16"].dtype == np.float16
    # Through the state_dict reader, as an importer reads it.
    assert set(load_state_dict(FIXTURES / "script.pt")) == set(tensors)


def test_key_selects_an_entry_for_torch_and_npz(tmp_path):
    w = np.arange(6, dtype=np.float32).reshape(2, 3)
    write_torch_file(tmp_path / "ck.tar", {"vq_model": {"w": w}, "opt": Namespace(a=1), "ep": 3})
    np.testing.assert_array_equal(load_state_dict(tmp_path / "ck.tar", key="vq_model")["w"], w)
    with pytest.raises(CheckpointError, match=r"ck.tar: no entry 'net'; entries are \['ep', "
                                              r"'opt', 'vq_model'\]"):
        load_state_dict(tmp_path / "ck.tar", key="net")
    with pytest.raises(CheckpointError, match=r"holds several entries \['opt', 'vq_model'\]; "
                                              "pass key="):
        load_state_dict(tmp_path / "ck.tar")
    np.savez(tmp_path / "ck.npz", **{"vq_model.w": w, "other.w": w + 1})
    np.testing.assert_array_equal(load_state_dict(tmp_path / "ck.npz", key="vq_model")["w"], w)
    with pytest.raises(CheckpointError, match="no entry 'net'"):
        load_state_dict(tmp_path / "ck.npz", key="net")


def test_writer_round_trip_and_strided_views(tmp_path):
    a = np.arange(24, dtype=np.float32).reshape(4, 6)
    obj = {"t": a.T, "h": a[:, 1:3].astype(np.float16), "i": np.arange(3), "b": a > 5,
           "opt": Namespace(x=2 ** 40, y=-1.5, z="s", n=None)}
    back = read_torch_file(write_torch_file(tmp_path / "w.pth", obj, archive="w"))
    for k in ("t", "h", "i", "b"):
        np.testing.assert_array_equal(back[k], obj[k])
        assert back[k].dtype == obj[k].dtype
    assert dict(back["opt"]) == dict(obj["opt"])


def _zip_with_pickle(path, payload: bytes, prefix: str = "archive"):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{prefix}/data.pkl", payload)
        z.writestr(f"{prefix}/byteorder", "little")
    return path


class _Shell:
    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


@pytest.mark.parametrize("suffix", [".tar", ".pt", ".pth"])
def test_malicious_pickle_is_refused_and_nothing_runs(tmp_path, suffix):
    marker = tmp_path / "ran"
    evil = pickle.dumps({"vq_model": {"w": _Shell(f"touch {marker}")}}, protocol=2)
    path = _zip_with_pickle(tmp_path / f"evil{suffix}", evil)
    with pytest.raises(CheckpointError, match=rf"evil\{suffix}: refused to load "
                                              r"(os|posix)\.system"):
        read_torch_file(path)
    with pytest.raises(CheckpointError, match="refused to load"):
        load_state_dict(path, key="vq_model")
    assert not marker.exists()


def test_other_classes_are_refused(tmp_path):
    for payload, name in [
        (pickle.dumps(collections.Counter(a=1), protocol=2), "collections.Counter"),
        (pickle.dumps(np.float32(1.0), protocol=2), "numpy"),
        (b"\x80\x02cbuiltins\neval\nX\x04\x00\x00\x001+1\x85R.", "builtins.eval"),
        (b"\x80\x02ctorch\nload\n)R.", "torch.load"),
    ]:
        path = _zip_with_pickle(tmp_path / "x.tar", payload)
        with pytest.raises(CheckpointError, match=rf"x.tar: refused to load {name}"):
            read_torch_file(path)


def test_files_that_are_not_torch_zips(tmp_path):
    with pytest.raises(CheckpointError, match=r"legacy.pt: a legacy \(pre-1.6, non-zip\) "
                                              "torch file"):
        read_torch_file(FIXTURES / "legacy.pt")
    (tmp_path / "text.tar").write_text("hello")
    with pytest.raises(CheckpointError, match="text.tar: not a torch zip archive"):
        read_torch_file(tmp_path / "text.tar")
    with zipfile.ZipFile(tmp_path / "other.pt", "w") as z:
        z.writestr("readme.txt", "x")
    with pytest.raises(CheckpointError, match=r"other.pt: not a torch zip archive \(expected "
                                              "one <name>/data.pkl"):
        read_torch_file(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        read_torch_file(tmp_path / "missing.tar")


def test_corrupt_archives_name_the_file(tmp_path):
    good = write_torch_file(tmp_path / "g.tar", {"w": np.ones((2, 3), np.float32)})
    with zipfile.ZipFile(good) as z:
        pkl = z.read("archive/data.pkl")
    # A storage entry missing, or shorter than the tensor needs.
    path = _zip_with_pickle(tmp_path / "nostorage.tar", pkl)
    with pytest.raises(CheckpointError, match=r"nostorage.tar: corrupt torch checkpoint "
                                              r"\(storage archive/data/0 is missing\)"):
        read_torch_file(path)
    with zipfile.ZipFile(tmp_path / "short.tar", "w") as z:
        z.writestr("archive/data.pkl", pkl)
        z.writestr("archive/data/0", b"\0" * 8)
    with pytest.raises(CheckpointError, match=r"short.tar: corrupt .*holds 8 bytes"):
        read_torch_file(tmp_path / "short.tar")
    # A truncated pickle.
    path = _zip_with_pickle(tmp_path / "trunc.tar", pkl[:40])
    with pytest.raises(CheckpointError, match="trunc.tar: corrupt torch checkpoint"):
        read_torch_file(path)
    # A truncated zip.
    (tmp_path / "cut.tar").write_bytes(good.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="cut.tar: "):
        read_torch_file(tmp_path / "cut.tar")
