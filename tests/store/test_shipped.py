"""Shipped models (store/shipped.py): a packed run loads and generates as the original does, a
changed tar is refused naming the file, and every model in the package's manifest verifies."""

from __future__ import annotations

import json

import numpy as np
import pytest

import tcat2m_jax
from tcat2m_jax.store import shipped

pytestmark = pytest.mark.slow  # uses the shared tiny run


@pytest.fixture
def packed(tiny_run, tmp_path, monkeypatch):
    models = tmp_path / "models"
    info = shipped.pack_run(tiny_run["workdir"], models / "tiny.tar")
    (models / "models.json").write_text(json.dumps({"tiny": {**info, "command": "test"}}))
    monkeypatch.setattr(shipped, "MODELS_DIR", models)
    monkeypatch.setattr(shipped, "SHIPPED_MANIFEST", models / "models.json")
    return models, info


def test_a_packed_run_generates_as_the_original(tiny_run, packed, tmp_path):
    models, info = packed
    again = shipped.pack_run(tiny_run["workdir"], tmp_path / "again.tar")
    assert again["sha256"] == info["sha256"]  # reproducible: names sorted, times zeroed
    run = shipped.shipped_run("tiny", cache_dir=tmp_path / "cache")
    assert not (run / "vq" / "checkpoints").exists() and (run / "mask" / "final").is_dir()
    assert shipped.shipped_run("tiny", cache_dir=tmp_path / "cache") == run  # extracted once
    a = tcat2m_jax.load(run).generate(["a person walks forward"], lengths=[40], seed=3)
    b = tcat2m_jax.load(tiny_run["workdir"]).generate(["a person walks forward"], lengths=[40],
                                                      seed=3)
    np.testing.assert_array_equal(a.codes, b.codes)


def test_a_changed_tar_or_an_unknown_name_is_refused(packed, tmp_path):
    models, _ = packed
    tar = models / "tiny.tar"
    data = bytearray(tar.read_bytes())
    data[len(data) // 2] ^= 1
    tar.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"tiny.tar: SHA-256 .* differs from the manifest"):
        shipped.shipped_run("tiny", cache_dir=tmp_path / "cache")
    with pytest.raises(KeyError, match="'nope': not in .*models.json .shipped: tiny"):
        shipped.shipped_run("nope", cache_dir=tmp_path / "cache")
    tar.unlink()
    with pytest.raises(FileNotFoundError, match="tiny.tar: the shipped model 'tiny' is missing"):
        shipped.shipped_run("tiny", cache_dir=tmp_path / "cache")
    with pytest.raises(FileNotFoundError, match="not found; train the 'mask' stage first"):
        (tmp_path / "half" / "vq" / "final").mkdir(parents=True)
        (tmp_path / "half" / "config.json").write_text("{}")
        shipped.pack_run(tmp_path / "half", tmp_path / "x.tar")


@pytest.mark.parametrize("name", sorted(json.loads(shipped.SHIPPED_MANIFEST.read_text()))
                         if shipped.SHIPPED_MANIFEST.is_file() else [])
def test_every_shipped_model_verifies_and_generates(name, tmp_path):
    entry = shipped.shipped_models()[name]
    assert (shipped.MODELS_DIR / entry["file"]).stat().st_size == entry["bytes"] <= 25 * 2**20
    run = shipped.shipped_run(name, cache_dir=tmp_path)
    # The manifest describes the model it ships: its config, and the evaluator of the test
    # report packed with it (a model replaced without its manifest entry fails here).
    report = json.loads((run / "quality.json").read_text())
    assert report["split"] == "test" and report["evaluator"]["weights_sha256"] in entry["quality"]
    assert json.loads((run / "config.json").read_text())["name"] == entry["config"]
    pipe = tcat2m_jax.load(run)
    features, joints = pipe.generate(["a person walks forward"], lengths=[40], seed=0).motion(0)
    assert features.shape == (40, 263) and np.isfinite(joints).all()
