"""`tcat2m import-official`: official release folders -> run directories, parity through the run.

Expected values: `out/*` of the golden fixtures (`tests/fixtures/golden`, produced by the official
TCA-T2M modules, Giat995/TCA-T2M @ 2afa644, torch 2.13.0 CPU, float32), whose `param/*` are the
weights of the fixture release (tests/official/official_release.py). Tolerance: 1e-4 of the largest
reference value (the issue's bar), for every output; measured in docs/official_import.md.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

import tcat2m_jax
from tcat2m_jax.cli import main
from tcat2m_jax.formats.torch_zip import CheckpointError, write_torch_file
from tcat2m_jax.official.options import read_opt
from tcat2m_jax.official.release import import_official
from tests.official.official_release import MASK, RES, VQ, write_release


def _rel(out, ref) -> float:
    return float(np.abs(np.asarray(out) - ref).max() / np.abs(ref).max())


@pytest.fixture(scope="module")
def t2m_run(golden, tmp_path_factory):
    """HumanML3D-like release with KCB and length estimator, imported by the CLI."""
    src = write_release(tmp_path_factory.mktemp("release"), golden)
    run = tmp_path_factory.mktemp("run") / "run"
    assert main(["import-official", str(src), "--out", str(run)]) == 0
    return src, run


def test_import_writes_a_run_that_matches_the_official_modules(t2m_run, golden, capsys):
    _, run = t2m_run
    report = json.loads((run / "import.json").read_text())
    assert report["dataset"] == "humanml3d"
    assert {k: v["params"] for k, v in report["modules"].items()} == {
        "vq": 993934, "mask": 107792, "res": 110144, "length": 435122}
    config = json.loads((run / "config.json").read_text())
    assert config["vq"]["use_kcb"] and config["vq"]["official_kcb_normalized"]
    assert config["vq"]["official_kcb_batch_attention"]
    assert (config["vq"]["num_codes"], config["vq"]["code_dim"], config["vq"]["num_quantizers"]) \
        == (16, 32, 3)
    assert config["transformer"]["num_heads"] == 4 and config["text"]["encoder"] == "clip"
    assert config["generation"]["cond_scale"] == 4.0

    pipe = tcat2m_jax.load(run)
    vq = nnx.merge(*pipe._vq)
    # Tokenizer: reconstruction (eval forward, KCB on) and decoding of given codes.
    g = golden("rvqvae_frb")
    x = jnp.asarray(g["in/x"])
    codes = jax.jit(lambda x: vq.tokenize(x, pipe.codebook))(x)
    np.testing.assert_array_equal(codes, g["out/encode_code_idx"])
    recon = jax.jit(lambda c: vq.decode_codes(c, pipe.codebook))(codes)
    assert _rel(recon, g["out/x_out"]) <= 1e-4
    code_indices = np.asarray(g["in/code_indices"])  # [B, N, Q], every row at full length
    decoded = pipe._decode(code_indices, np.full(len(code_indices), code_indices.shape[1]))
    mean, std = np.load(run / "meta" / "mean.npy"), np.load(run / "meta" / "std.npy")
    assert _rel(decoded, g["out/forward_decoder"] * std + mean) <= 1e-4
    # Masked transformer (read from the file torch wrote): logits [B, N, K] vs official [B, K, N].
    m = nnx.merge(*pipe._mask)
    g = golden("mtrans_text")
    logits = jax.jit(lambda: m.logits(jnp.asarray(g["in/ids"]), jnp.asarray(g["in/cond"]),
                                      jnp.asarray(g["in/padding_mask"])))()
    assert _rel(np.asarray(logits).transpose(0, 2, 1), g["out/logits"]) <= 1e-4
    # Residual transformer.
    r = nnx.merge(*pipe._res)
    g = golden("rtrans_text_shareweight")

    @jax.jit
    def res_logits():
        q = jnp.asarray(g["in/qids"])
        hist = r.history_sum(jnp.asarray(g["in/all_indices"]), q)
        return r.project(r.hidden(hist, q, jnp.asarray(g["in/cond"]),
                                  jnp.asarray(g["in/padding_mask"])), q)

    assert _rel(np.asarray(res_logits()).transpose(0, 2, 1), g["out/logits"]) <= 1e-4
    # Length estimator.
    le = nnx.merge(*pipe._length)
    g = golden("length_estimator")
    assert _rel(jax.jit(le)(jnp.asarray(g["in/text_emb"])), g["out/logits"]) <= 1e-4


def test_generate_from_the_imported_run(t2m_run, tmp_path, capsys):
    _, run = t2m_run
    out = tmp_path / "gen"
    assert main(["generate", "a person walks forward", "--run", str(run), "--out", str(out),
                 "--no-render", "--seed", "3"]) == 0
    (entry,) = json.loads((out / "index.json").read_text())
    features = np.load(entry["features"])
    assert features.shape[1] == 263 and 40 <= features.shape[0] <= 196
    assert np.all(np.isfinite(features))


@pytest.mark.slow  # a training run
def test_training_an_imported_run_fine_tunes_the_released_weights(golden, tmp_path):
    """A stage with an imported final/ and no checkpoints starts from the released module: one
    step (its warmed-up learning rate is lr / warmup_steps = 1e-7) leaves every weight within
    1e-5 of the imported one, where a random initialisation is ~0.1 away."""
    from tcat2m_jax.data.synthetic import write_synthetic_dataset
    from tcat2m_jax.pipeline import read_run_config
    from tcat2m_jax.store.run_dir import load_stage
    from tcat2m_jax.train.transformer_loop import train_mask

    src = write_release(tmp_path / "release", golden)
    run = tmp_path / "run"
    assert main(["import-official", str(src), "--out", str(run)]) == 0
    data = tmp_path / "data"
    write_synthetic_dataset(data, clips_per_category=6, seed=0)
    imported = nnx.state(load_stage(run, "mask"), nnx.Param)
    config = read_run_config(run).replace(transformer_train={"num_steps": 1})
    summary = train_mask(config, data_dir=data, workdir=run, progress=False)
    assert summary["fine_tuned"] and summary["final_step"] == 1
    tuned = nnx.state(load_stage(run, "mask"), nnx.Param)
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                         tuned, imported)
    assert max(jax.tree.leaves(moved)) < 1e-5


def test_cli_prints_what_it_imported(golden, tmp_path, capsys):
    src = write_release(tmp_path / "src", golden, dataset="kit", kcb=False, frb_flag=None,
                        length=False)
    run = tmp_path / "run"
    assert main(["import-official", str(src / "kit"), "--out", str(run)]) == 0
    text = capsys.readouterr().out
    assert "vq" in text and "993,934" not in text  # KIT widths: another count
    assert "KCB off (opt.txt has no frb_flag; refine_* tensors absent" in text
    assert "no length estimator" in text and "text_mot_match" in text
    config = json.loads((run / "config.json").read_text())
    assert config["data"]["dataset"] == "kit" and config["data"]["feature_dim"] == 251
    assert config["generation"]["cond_scale"] == 2.0 and not config["vq"]["use_kcb"]
    pipe = tcat2m_jax.load(run)
    assert pipe._length is None and pipe.mean.shape == (251,)
    # Importing into a folder that holds a run is refused unless --overwrite.
    assert main(["import-official", str(src), "--out", str(run)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert main(["import-official", str(src), "--out", str(run), "--overwrite"]) == 0


@pytest.mark.parametrize("dataset,kcb,frb_flag,length", [
    ("t2m", False, False, True),  # TCA-T2M tokenizer trained without the KCB
    ("kit", True, True, True),
])
def test_release_variants(golden, tmp_path, dataset, kcb, frb_flag, length):
    src = write_release(tmp_path / "src", golden, dataset=dataset, kcb=kcb, frb_flag=frb_flag,
                        length=length)
    report = import_official(src, tmp_path / "run")
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["vq"]["use_kcb"] is kcb
    assert config["data"]["dataset"] == {"t2m": "humanml3d", "kit": "kit"}[dataset]
    assert ("length" in report["modules"]) is length
    if not kcb:
        assert any("refine_* (KCB) tensors, the KCB being off" in s for s in report["ignored"])
    pipe = tcat2m_jax.load(tmp_path / "run")
    if dataset == "t2m" and not kcb:  # the same weights' official forward with frb_flag=False
        g = golden("rvqvae_nofrb")
        vq = nnx.merge(*pipe._vq)
        recon = jax.jit(lambda x: vq.decode_codes(vq.tokenize(x, pipe.codebook),
                                                  pipe.codebook))(jnp.asarray(g["in/x"]))
        assert _rel(recon, g["out/x_out"]) <= 1e-4
    # --kcb overrides opt.txt.
    report = import_official(src, tmp_path / "run2", kcb=not kcb)
    assert f"KCB {'off' if kcb else 'on'} (--kcb)" in report["switches"]


def test_several_models_are_chosen_by_name(golden, tmp_path, capsys):
    import shutil

    src = write_release(tmp_path / "src", golden)
    d = src / "t2m"
    shutil.copytree(d / VQ, d / "rvq_other")  # the mask transformer's opt.txt names VQ
    shutil.copytree(d / MASK, d / "t2m_other")
    err = _err(capsys, src, "--out", tmp_path / "run")
    assert "several mask models (['t2m_fixture', 't2m_other']); choose one with --mask-name" \
        in err
    report = import_official(src, tmp_path / "run", mask_name=MASK)
    assert report["modules"]["vq"]["name"] == VQ and report["modules"]["mask"]["name"] == MASK
    # A failed --overwrite import leaves the earlier run as it was.
    (d / VQ / "meta" / "mean.npy").write_bytes(b"junk")
    before = (tmp_path / "run" / "import.json").read_text()
    err = _err(capsys, src, "--out", tmp_path / "run", "--mask-name", MASK, "--overwrite")
    assert "mean.npy: not a readable .npy" in err
    assert (tmp_path / "run" / "import.json").read_text() == before
    tcat2m_jax.load(tmp_path / "run")


def test_opt_txt_is_typed_like_the_official_get_opt(tmp_path):
    p = tmp_path / "opt.txt"
    p.write_text("------------ Options -------------\nbatch_size: 256\nlr: 0.0002\n"
                 "shared_codebook: False\nname: rvq_nq6\nmilestones: [150000, 250000]\n"
                 "-------------- End ----------------\n")
    assert read_opt(p) == {"batch_size": 256, "lr": 0.0002, "shared_codebook": False,
                           "name": "rvq_nq6", "milestones": "[150000, 250000]"}
    p.write_text("batch_size 256\n")
    with pytest.raises(ValueError, match=r"opt.txt:1: expected 'key: value'"):
        read_opt(p)


def _err(capsys, *argv) -> str:
    assert main(["import-official", *map(str, argv)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tcat2m: error: ") and "\n" not in err
    return err


def test_errors_name_the_release_file(golden, tmp_path, capsys):
    src = write_release(tmp_path / "src", golden)
    d = src / "t2m"
    out = tmp_path / "run"
    # A missing file is named, with which release file it is.
    (d / VQ / "meta" / "std.npy").unlink()
    assert f"{VQ}/meta/std.npy: not found (the tokenizer's dataset std" in \
        _err(capsys, src, "--out", out)
    np.save(d / VQ / "meta" / "std.npy", np.ones(263, np.float32))
    res_ckpt = d / RES / "model" / "net_best_fid.tar"
    moved = res_ckpt.with_name("elsewhere.bin")
    res_ckpt.rename(moved)
    assert "missing the residual transformer checkpoint <res>/model/net_best_fid.tar" in \
        _err(capsys, src, "--out", out)
    moved.rename(res_ckpt)
    # A shape mismatch names the tensor, the expected and the found shape.
    state = {k[6:]: v for k, v in golden("length_estimator").items() if k.startswith("param/")}
    state["output.4.weight"] = np.zeros((256, 500), np.float32)
    length_ckpt = d / "length_estimator" / "model" / "finest.tar"
    good = length_ckpt.read_bytes()
    write_torch_file(length_ckpt, {"estimator": state})
    err = _err(capsys, src, "--out", out)
    assert "finest.tar ['estimator']: key 'output.4.weight' has shape (256, 500), expected " \
           "(256, 512)" in err
    length_ckpt.write_bytes(good)
    # An unknown key layout says which model it looked like.
    write_torch_file(length_ckpt, {"estimator": {"fc.weight": np.zeros((2, 2), np.float32)}})
    err = _err(capsys, src, "--out", out)
    assert "finest.tar ['estimator']: missing key 'output.0.weight'" in err
    assert "does not match the length model layout" in err
    length_ckpt.write_bytes(good)
    # A file that is not a torch zip archive says so.
    (d / MASK / "model" / "latest.tar").write_bytes(b"not a zip")
    assert "latest.tar: not a torch zip archive" in _err(capsys, src, "--out", out)
    assert not out.exists()  # nothing written by any failed import
    assert "SRC " in _err(capsys, tmp_path / "nowhere", "--out", out)
    assert "--clip" in _err(capsys, src, "--out", out, "--clip", tmp_path / "no.pt")


def test_malicious_checkpoint_in_a_release_is_refused(golden, tmp_path, capsys):
    import pickle
    import zipfile

    from tests.formats.test_torch_zip import _Shell

    src = write_release(tmp_path / "src", golden)
    marker = tmp_path / "ran"
    path = src / "t2m" / RES / "model" / "net_best_fid.tar"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", pickle.dumps(
            {"res_transformer": {"w": _Shell(f"touch {marker}")}}, protocol=2))
    err = _err(capsys, src, "--out", tmp_path / "run")
    assert "net_best_fid.tar: refused to load" in err and "system" in err
    assert not marker.exists() and not (tmp_path / "run").exists()
    # The CLIP weights path of a run comes from its config.json: also read safely.
    from tcat2m_jax.nn.text.clip import read_clip_weights

    clip = tmp_path / "ViT-B-32.pt"
    with zipfile.ZipFile(clip, "w") as z:
        z.writestr("ViT-B-32/data.pkl", pickle.dumps(_Shell(f"touch {marker}"), protocol=2))
    with pytest.raises(CheckpointError, match="ViT-B-32.pt: refused to load"):
        read_clip_weights(clip)
    assert not marker.exists()


def test_one_transformer_section_for_both_released_transformers():
    """share_weight comes from the residual transformer, training-only differences are noted,
    another architecture is refused naming the field."""
    from tcat2m_jax.config import TransformerConfig
    from tcat2m_jax.official.release import ReleaseError, _one_transformer

    mask = TransformerConfig(latent_dim=64, num_heads=4, share_weight=False, dropout=0.2)
    res = TransformerConfig(latent_dim=64, num_heads=4, share_weight=True, dropout=0.1)
    mask_tc, res_tc, notes = _one_transformer(mask, res, "res.tar")
    assert mask_tc == res_tc and mask_tc.share_weight and mask_tc.dropout == 0.2
    assert notes == ["res_transformer opt.txt dropout=0.1 (training only; the run keeps the "
                     "masked transformer's 0.2)"]
    with pytest.raises(ReleaseError, match=r"res.tar: the residual transformer's architecture "
                       r"differs .*num_layers: mask 6, res 2"):
        _one_transformer(mask, TransformerConfig(latent_dim=64, num_heads=4, num_layers=2),
                         "res.tar")
