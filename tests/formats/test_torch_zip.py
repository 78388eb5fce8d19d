"""Tests of `tcat2m_jax.formats.torch_zip`: torch's formats read without torch, and nothing else.

Fixtures tests/fixtures/torch/*: written by torch 2.13.0 (tests/fixtures/make_torch_fixtures.py);
`*_expected.npz` hold torch's own view of the same tensors (`.numpy()` of `torch.load` /
`torch.jit.load(...).state_dict()`), release/manifest.json its view of the official trainers'
bookkeeping (`torch_view`).
"""

from __future__ import annotations

import builtins
import collections
import hashlib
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
from tests.conftest import GOLDEN, ROOT
from tests.fixtures.release_checkpoints import manifest, rebuild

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


@pytest.mark.parametrize("name", ["vq.tar", "mask.tar", "res.tar", "length.tar",
                                  "evaluator.tar"])
def test_reads_the_official_trainers_checkpoints(golden, tmp_path, name):
    """The files torch wrote as the official trainers save them (state_dicts, AdamW / Adam
    `optimizer.state_dict()` and `MultiStepLR.state_dict()` after 4 steps): every entry as
    torch saw it (manifest.json's `torch_view`), the weights equal to the golden ones."""
    golden("rvqvae_frb")
    want = manifest()["files"][name]["torch_view"]
    obj = read_torch_file(rebuild(name, tmp_path / name, GOLDEN))
    assert sorted(obj) == want["keys"]
    assert {k: obj[k] for k in want["scalars"]} == want["scalars"]
    for key, metadata in want["metadata"].items():  # state_dicts: OrderedDict + _metadata
        assert isinstance(obj[key], collections.OrderedDict)
        assert obj[key]._metadata == metadata
        assert all(isinstance(v, np.ndarray) for v in obj[key].values())
    for key, opt in want["optimizers"].items():
        groups = obj[key]["param_groups"]
        assert [dict(g, betas=list(g["betas"])) for g in groups] == opt["param_groups"]
        assert all(isinstance(g["betas"], tuple) for g in groups)  # (0.9, 0.99): a tuple
        assert groups[0]["foreach"] is None and groups[0]["amsgrad"] is False
        state = obj[key]["state"]
        assert sorted(state) == sorted(int(i) for i in opt["state"]) and state
        for i, entry in opt["state"].items():
            got = state[int(i)]
            assert got["step"].shape == () and float(got["step"]) == entry["step"]
            for k in ("exp_avg", "exp_avg_sq"):
                assert hashlib.sha256(got[k].tobytes()).hexdigest()[:16] == entry[k]
    for key, sched in want["schedulers"].items():
        milestones = obj[key]["milestones"]
        assert type(milestones) is collections.Counter
        assert sorted(map(list, milestones.items())) == sched["milestones"]
        assert dict(obj[key], milestones=sched["milestones"]) == sched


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
        (pickle.dumps(collections.defaultdict(int, a=1), protocol=2), "collections.defaultdict"),
        (pickle.dumps(np.float32(1.0), protocol=2), "numpy"),
        (b"\x80\x02cbuiltins\neval\nX\x04\x00\x00\x001+1\x85R.", "builtins.eval"),
        (b"\x80\x02ctorch\nload\n)R.", "torch.load"),
    ]:
        path = _zip_with_pickle(tmp_path / "x.tar", payload)
        with pytest.raises(CheckpointError, match=rf"x.tar: refused to load {name}"):
            read_torch_file(path)


# --- the bookkeeping allowances (Counter, OrderedDict with _metadata, optimizer and scheduler
# states) let no code through: each is tried with a payload that would create `marker`.


class EvilCounter(collections.Counter):
    """A Counter subclass: pickled by reference to this class (`tests...EvilCounter`)."""


class ShellCounter(collections.Counter):
    """A Counter subclass whose pickle is a call of os.system."""

    def __init__(self, command=""):
        super().__init__({150000: 1})
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class SmuggledMilestones:
    """Pickles as `collections.Counter({150000: <os.system call>})`: the allowed global, with
    the call inside its argument."""

    def __init__(self, command):
        self.command = command

    def __reduce_ex__(self, protocol):
        return (collections.Counter, ({150000: _Shell(self.command), 250000: 1},))


class NestedReduceEx:
    """`__reduce_ex__` returning allowed callables around one whose own `__reduce_ex__` is
    eval: an OrderedDict whose items, or whose BUILD state, or a Counter whose dict, holds it."""

    def __init__(self, command, how):
        self.command, self.how = command, how

    def __reduce_ex__(self, protocol):
        inner = _Eval(f"__import__('os').system({self.command!r})")
        if self.how == "items":
            return (collections.OrderedDict, (), None, None, iter([("w", inner)]))
        if self.how == "build_state":  # what a state_dict's _metadata rides on
            return (collections.OrderedDict, (), {"_metadata": inner})
        return (collections.Counter, ({1: NestedReduceEx(self.command, "items")},))


class _Eval:
    def __init__(self, source):
        self.source = source

    def __reduce_ex__(self, protocol):
        return (builtins.eval, (self.source,))


def _scheduler(milestones) -> dict:
    return {"milestones": milestones, "gamma": 0.1, "base_lrs": [2e-4], "last_epoch": 4,
            "_step_count": 5, "_is_initial": False, "_get_lr_called_within_step": False,
            "_last_lr": [2e-4]}


def _official(**changes) -> dict:
    """An official-trainer checkpoint's layout, as plain Python objects."""
    obj = {"vq_model": _with_metadata(collections.OrderedDict([("", {"version": 1})])),
           "opt_vq_model": {"state": {0: {"step": 4.0}}, "param_groups": [
               {"lr": 2e-4, "betas": (0.9, 0.99), "foreach": None, "fused": None,
                "amsgrad": False, "params": [0]}]},
           "scheduler": _scheduler(collections.Counter({150000: 1, 250000: 1})),
           "ep": 3, "total_it": 30}
    obj.update(changes)
    return obj


@pytest.mark.parametrize("protocol", [2, 4])
def test_the_official_layout_itself_is_read(tmp_path, protocol):
    path = _zip_with_pickle(tmp_path / "ok.tar", pickle.dumps(_official(), protocol=protocol))
    obj = read_torch_file(path)
    assert obj == _official() and type(obj["scheduler"]["milestones"]) is collections.Counter
    assert obj["vq_model"]._metadata == {"": {"version": 1}}


_CASES = {
    "counter_subclass": lambda cmd: _official(scheduler=_scheduler(EvilCounter({150000: 1}))),
    "counter_subclass_reducing_to_system": lambda cmd: _official(
        scheduler=_scheduler(ShellCounter(cmd))),
    "system_in_milestones": lambda cmd: _official(scheduler=_scheduler(SmuggledMilestones(cmd))),
    "system_in_scheduler": lambda cmd: _official(
        scheduler=dict(_scheduler(collections.Counter({1: 1})), gamma=_Shell(cmd))),
    "system_in_optimizer_state": lambda cmd: _official(
        opt_vq_model={"state": {0: {"step": _Shell(cmd)}}, "param_groups": []}),
    "system_in_param_groups": lambda cmd: _official(
        opt_vq_model={"state": {}, "param_groups": [{"betas": (0.9, _Shell(cmd))}]}),
    "system_in_metadata": lambda cmd: _official(vq_model=_with_metadata(
        {"": {"version": _Shell(cmd)}})),
    "nested_reduce_ex_items": lambda cmd: _official(vq_model=NestedReduceEx(cmd, "items")),
    "nested_reduce_ex_build_state": lambda cmd: _official(
        vq_model=NestedReduceEx(cmd, "build_state")),
    "nested_reduce_ex_counter": lambda cmd: _official(
        scheduler=_scheduler(NestedReduceEx(cmd, "counter"))),
}


def _with_metadata(metadata) -> collections.OrderedDict:
    state_dict = collections.OrderedDict(w=1.0)
    state_dict._metadata = metadata
    return state_dict


@pytest.mark.parametrize("protocol", [2, 4])
@pytest.mark.parametrize("case", sorted(_CASES))
def test_bookkeeping_allowances_let_no_code_run(tmp_path, protocol, case):
    marker = tmp_path / "ran"
    payload = pickle.dumps(_CASES[case](f"touch {marker}"), protocol=protocol)
    path = _zip_with_pickle(tmp_path / "net_best_fid.tar", payload)
    refused = {"counter_subclass": r"tests\.formats\.test_torch_zip\.EvilCounter",
               "nested_reduce_ex_items": r"(builtins|__builtin__)\.eval",
               "nested_reduce_ex_build_state": r"(builtins|__builtin__)\.eval",
               "nested_reduce_ex_counter": r"(builtins|__builtin__)\.eval"}.get(
        case, r"(os|posix)\.system")
    with pytest.raises(CheckpointError, match=rf"net_best_fid.tar: refused to load {refused}"):
        read_torch_file(path)
    assert not marker.exists()


@pytest.mark.parametrize("case", sorted(set(_CASES) - {"counter_subclass"}))
def test_the_refused_payloads_are_live(tmp_path, case):
    """The check above can fail: Python's own unpickler runs each payload's command."""
    marker = tmp_path / "ran"
    pickle.loads(pickle.dumps(_CASES[case](f"touch {marker}"), protocol=2))
    assert marker.exists()


@pytest.mark.parametrize("args,message", [
    (b"X\x03\x00\x00\x00abc\x85", "rebuilt from str"),  # Counter("abc"): an iterable
    (b"ccollections\nOrderedDict\n)R\x85", "rebuilt from OrderedDict"),  # a dict subclass
    (b"}K\x01K\x02s}\x86", "rebuilt from dict, dict"),
    (b"}\x88K\x01s\x85", "entry bool: int"),  # {True: 1}
    (b"}K\x01X\x01\x00\x00\x00as\x85", "entry int: str"),  # {1: "a"}
])
def test_counter_is_rebuilt_only_from_a_plain_dict_of_counts(tmp_path, args, message):
    path = _zip_with_pickle(tmp_path / "c.tar", b"\x80\x02ccollections\nCounter\n" + args
                            + b"R.")
    with pytest.raises(CheckpointError, match=rf"c.tar: corrupt .*Counter.*{message}"):
        read_torch_file(path)
    # NEWOBJ (cls.__new__) on the stand-in is no way around it either.
    path = _zip_with_pickle(tmp_path / "n.tar", b"\x80\x02ccollections\nCounter\n)\x81.")
    with pytest.raises(CheckpointError, match="n.tar: corrupt"):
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
