"""The export surface: `Motions.save(formats=...)`, `tcat2m export`, `tcat2m data from-bvh`,
`--export` on generate / edit (flags parsed), one-line errors."""

from __future__ import annotations

import json

import numpy as np

from tcat2m_jax import cli
from tcat2m_jax.export import FORMATS
from tcat2m_jax.formats.bvh import read_bvh
from tcat2m_jax.pipeline import Motions
from tests.motion._synthetic_body import write_synthetic_body


def _features(shared_data, frames=40):
    return np.load(shared_data / "humanml3d" / "new_joint_vecs" / "012314.npy")[:frames]


def test_motions_save_formats(shared_data, tmp_path):
    from tcat2m_jax.motion import recover_from_ric

    feats = _features(shared_data).astype(np.float32)
    joints = np.asarray(recover_from_ric(feats, 22))
    motions = Motions(texts=["a walk"], lengths=np.array([40]), features=feats[None],
                      joints=joints[None], codes=np.zeros((1, 10, 6), int), fps=20.0,
                      skeleton="humanml3d")
    body = write_synthetic_body(tmp_path / "body.npz")
    [entry] = motions.save(tmp_path / "out", formats="bvh,smpl,mesh,npy", body_model=body)
    for key in ("bvh", "smpl", "glb", "features", "joints"):
        assert (tmp_path / "out" / entry[key].split("/")[-1]).exists(), key
    assert entry["feet_cleaned"] and entry["body_joint_error_m"] < 0.03
    assert not (tmp_path / "out" / "sample00_a_walk.gif").exists()
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert index[0]["smpl"] == entry["smpl"]


def test_export_command(shared_data, tmp_path, capsys):
    np.save(tmp_path / "m.npy", _features(shared_data))
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "bvh,smpl",
                     "--out", str(tmp_path / "x")]) == 0
    entry = json.loads(capsys.readouterr().out)
    assert entry["bvh"].endswith("m.bvh") and entry["smpl"].endswith("m_smpl.npz")
    assert entry["root_follows_feet"] is False  # the root keeps its path by default
    assert json.loads((tmp_path / "x" / "index.json").read_text()) == [entry]
    # An existing file is not replaced; a mesh needs a body model; a bad format is named.
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "bvh",
                     "--out", str(tmp_path / "x")]) == 2
    assert "exists" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "mesh",
                     "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tcat2m: error: --to mesh: needs --body-model") and err.count("\n") == 1
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "mesh", "--out",
                     str(tmp_path / "y"), "--body-model", str(tmp_path / "nope.npz")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "bvh", "--out",
                     str(tmp_path / "w"), "--root-follows-feet", "--no-clean-feet"]) == 2
    assert "--root-follows-feet: applies to the foot clean-up" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "bvh", "--out",
                     str(tmp_path / "w"), "--root-follows-feet", "--names", "mixamo",
                     "--scale", "100"]) == 0
    entry = json.loads(capsys.readouterr().out)
    assert entry["root_follows_feet"] is True
    bvh = read_bvh(tmp_path / "w" / "m.bvh")
    assert bvh["names"][0] == "mixamorig:Hips"
    assert 30 < np.linalg.norm(bvh["offsets"], axis=-1).max() < 60  # centimetres: a shin
    # The same motion exported again replaces its index entry; another one is added.
    np.save(tmp_path / "j.npy", np.zeros((3, 22, 3)) + [0.0, 1.0, 0.0])
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "bvh", "--out",
                     str(tmp_path / "w"), "--overwrite"]) == 0
    assert cli.main(["export", str(tmp_path / "j.npy"), "--to", "json", "--out",
                     str(tmp_path / "w")]) == 0
    capsys.readouterr()
    index = json.loads((tmp_path / "w" / "index.json").read_text())
    assert [sorted(k for k in e if k in ("bvh", "json")) for e in index] == [["bvh"], ["json"]]
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "bvh", "--out",
                     str(tmp_path / "v"), "--names", "maya"]) == 2
    assert capsys.readouterr().err.startswith("tcat2m: error: --names: expected one of")
    np.save(tmp_path / "bad.npy", np.zeros((5, 7)))
    assert cli.main(["export", str(tmp_path / "bad.npy"), "--to", "bvh",
                     "--out", str(tmp_path / "z")]) == 2
    assert "expected [T, 263] features or [T, 22, 3] joints" in capsys.readouterr().err


def test_a_body_model_that_cannot_be_fitted_is_one_line_and_leaves_nothing(shared_data,
                                                                           tmp_path, capsys):
    from tests.motion._synthetic_body import write_tube_body

    np.save(tmp_path / "m.npy", _features(shared_data))
    tube = write_tube_body(tmp_path / "tube.npz")  # zero shape blend shapes
    assert cli.main(["export", str(tmp_path / "m.npy"), "--to", "bvh,smpl,mesh", "--out",
                     str(tmp_path / "x"), "--body-model", str(tube)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tcat2m: error: --body-model {tube}: body model: its shape blend "
                          "shapes") and err.count("\n") == 1, err
    assert "Singular" not in err
    assert not [p for p in (tmp_path / "x").rglob("*")]  # no .bvh, no index.json


def test_flags_and_from_bvh_errors(tmp_path, capsys):
    assert cli.options.FORMATS == FORMATS
    args = cli.build_parser().parse_args(["generate", "a walk", "--run", "r", "--out", "o",
                                          "--export", "bvh,mp4"])
    assert args.export == ("bvh", "mp4") and args.body_model is None
    # The export options: one group, the same flags on generate, edit and export.
    groups = {}
    for argv in (["generate", "a walk", "--run", "r", "--out", "o"],
                 ["edit", "m.npy", "a jump", "--start", "0", "--end", "4", "--run", "r", "--out",
                  "o"], ["export", "m.npy", "--to", "bvh", "--out", "o"]):
        parser = cli.build_parser()._subparsers._group_actions[0].choices[argv[0]]
        [group] = [g for g in parser._action_groups if g.title.startswith("export options")]
        groups[argv[0]] = sorted(a.dest for a in group._group_actions if a.dest != "export")
        args = cli.build_parser().parse_args(argv + ["--branches", "fit", "--up", "y",
                                                     "--names", "rigify", "--scale", "100"])
        assert cli.options.export_options(args) == {
            "clean_feet": True, "keep_root": True, "names": "rigify", "branches": "fit",
            "scale": 100.0, "up": "y", "gender": "neutral"}
    assert groups["generate"] == groups["edit"] == groups["export"]
    assert cli.main(["data", "from-bvh", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert "folder not found" in capsys.readouterr().err
