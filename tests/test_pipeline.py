"""The Python API's checks on the shared tiny run: edit keeps every frame, bad values are
refused with the argument's name, a run whose configs disagree or whose stage is damaged is
refused at load with the stage, the file and what to do."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

import tcat2m_jax


@pytest.fixture(scope="module")
def run(tiny_run):
    return tiny_run


@pytest.fixture(scope="module")
def pipe(run):
    return tcat2m_jax.load(run["workdir"])


@pytest.fixture(scope="module")
def source(pipe):
    features, _ = pipe.generate(["a person walks forward"], [196], seed=1).motion(0)
    return np.concatenate([features, features[::-1]])[:300]  # 300 frames, > max_motion_length


def test_residuals_from_base_keep_the_given_base_layer(pipe, source):
    """The residual transformer alone on a motion's own base layer: layer 0 of the result is
    the tokenizer's code of the motion (what generating it from its text keeps), past each
    length every layer is -1, and the decoded features have the motion's shape."""
    import jax

    feats = np.stack([source[:96], source[100:196]])                  # [2, 96, F]
    frames = np.array([96, 60])
    cond = pipe.encode_text(["a person walks forward", "a person jumps"])
    out = pipe.residuals_from_base(cond, feats, frames, key=jax.random.key(0))
    codes = out.codes
    assert codes.shape == (2, 24, pipe.num_quantizers) and out.features.shape == feats.shape
    assert list(out.lengths) == [96, 60] and out.motion(1)[1].shape[0] == 60
    own = pipe.residuals_from_base(cond[:1], feats[:1], frames[:1], key=jax.random.key(1))
    np.testing.assert_array_equal(codes[0, :, 0], own.codes[0, :, 0])  # the base is the input's
    assert (codes[1, 15:] == -1).all() and (codes[1, :15] >= 0).all()
    with pytest.raises(ValueError, match="T a multiple of 4"):
        pipe.residuals_from_base(cond, feats[:, :95], frames, key=jax.random.key(0))
    with pytest.raises(ValueError, match="frames: expected 2 integers"):
        pipe.residuals_from_base(cond, feats, np.array([96, 62]), key=jax.random.key(0))


def test_reconstruct_codes_each_motion_at_its_own_length(pipe, source):
    """The tokenizer's reconstruction: the same codes and motion for a row alone as in a
    padded batch, the base layer the one `residuals_from_base` keeps, bad shapes refused."""
    import jax

    feats = np.stack([source[:96], source[100:196]])                  # [2, 96, F]
    frames = np.array([96, 60])
    rec = pipe.reconstruct(feats, frames)
    assert rec.codes.shape == (2, 24, pipe.num_quantizers) and list(rec.lengths) == [96, 60]
    assert (rec.codes[1, 15:] == -1).all() and (rec.codes[1, :15] >= 0).all()
    alone = pipe.reconstruct(feats[1:, :60], frames[1:])
    np.testing.assert_array_equal(alone.codes[0], rec.codes[1, :15])
    np.testing.assert_allclose(alone.motion(0)[0], rec.motion(1)[0], atol=1e-5)
    assert rec.motion(1)[0].shape == (60, feats.shape[2])
    cond = pipe.encode_text(["a", "b"])
    base = pipe.residuals_from_base(cond, feats, frames, key=jax.random.key(0)).codes
    np.testing.assert_array_equal(base[..., 0], rec.codes[..., 0])
    with pytest.raises(ValueError, match="features: expected"):
        pipe.reconstruct(feats[:, :95], frames)
    with pytest.raises(ValueError, match="frames: expected 2 integers"):
        pipe.reconstruct(feats, np.array([96, 62]))


@pytest.mark.parametrize("frames, start, end", [(300, 20, 60), (300, 250, 300), (83, 40, 83)])
def test_edit_returns_every_frame_of_the_motion(pipe, source, frames, start, end):
    features = source[:frames]
    edited = pipe.edit(features, "a person jumps", start=start, end=end, seed=2)
    assert list(edited.lengths) == [frames]
    out, joints = edited.motion(0)
    assert out.shape == features.shape and joints.shape == (frames, 22, 3)
    np.testing.assert_array_equal(out[:start], features[:start])
    np.testing.assert_array_equal(out[end:], features[end:])
    assert not np.allclose(out[start:end], features[start:end])


@pytest.mark.parametrize("features, kwargs, match", [
    ("complex", dict(start=0, end=40), r"features: dtype complex64, expected real numbers"),
    ("long", dict(start=0, end=250), r"the edited range has 250 frames, at most 196 fit"),
    ("long", dict(start=10.5, end=40), r"start: expected an integer frame, got 10.5"),
])
def test_edit_argument_errors(pipe, source, features, kwargs, match):
    value = source.astype(np.complex64) if features == "complex" else source
    with pytest.raises(ValueError, match=match):
        pipe.edit(value, "jump", **kwargs)


@pytest.mark.parametrize("lengths, kwargs, match", [
    ([float("inf")], {}, r"lengths\[0\]: expected a finite number of frames, got inf"),
    ([float("nan")], {}, r"lengths\[0\]: expected a finite number of frames, got nan"),
    ([80], dict(seed=2**64), r"seed: expected an integer in \[0, 4294967295\]"),
    ([80], dict(seed=-1), r"seed: expected an integer in \[0, 4294967295\]"),
    ([80], dict(num_samples=1.5), r"num_samples: expected an integer in \[1, 1000\] \(motions "
                                  r"per prompt\), got 1.5"),
    ([80], dict(num_samples=1001), r"num_samples: expected an integer in \[1, 1000\]"),
    ([80], dict(steps=0), r"^steps: expected in \[1, 1000\], got 0"),
    ([80], dict(topk_ratio=1.0), r"^topk_ratio: expected in \[0, 1\), got 1.0"),
    ([80], dict(cond_scale=float("nan")), r"cond_scale: expected a finite number, got nan"),
    ([80], dict(guidance=2.0), r"unexpected keyword argument 'guidance'"),
])
def test_generate_value_errors(pipe, lengths, kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        pipe.generate(["walk"], lengths, **kwargs)


def test_generation_settings_are_per_call_and_change_the_sample(pipe):
    """The run's settings by default; an override changes the sample and only that call."""
    default = pipe.generate(["a person walks"], [80], seed=3).codes
    again = pipe.generate(["a person walks"], [80], seed=3, **{
        name: getattr(pipe.config.generation, name) for name in
        ("steps", "cond_scale", "res_cond_scale", "temperature", "topk_ratio")}).codes
    np.testing.assert_array_equal(again, default)  # spelled-out defaults: the same motion
    greedy = pipe.generate(["a person walks"], [80], seed=3, temperature=0.0, steps=4).codes
    assert not np.array_equal(greedy, default)
    np.testing.assert_array_equal(pipe.generate(["a person walks"], [80], seed=3).codes, default)
    assert pipe.settings(cond_scale=2).cond_scale == 2.0
    assert pipe.settings().steps == pipe.config.generation.steps


@pytest.fixture
def copy(run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(run["workdir"], dst)
    return dst


def _edit_json(path, section, field, value):
    config = json.loads(path.read_text())
    config[section][field] = value
    path.write_text(json.dumps(config))


def _truncate_files(directory):
    for f in directory.rglob("*"):
        if f.is_file():
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def test_run_config_that_disagrees_with_the_stages_is_refused(copy):
    _edit_json(copy / "config.json", "data", "max_motion_length", 400)
    with pytest.raises(ValueError, match=r"config.json and .*vq/final/config.json \(the config "
                       r"the vq stage was trained with\) differ: data.max_motion_length: run "
                       r"400, vq 196; one of them was edited"):
        tcat2m_jax.load(copy)


def test_edited_stage_config_is_refused(copy):
    _edit_json(copy / "res" / "final" / "config.json", "transformer", "latent_dim", 128)
    with pytest.raises(ValueError, match=r"res stage was trained with\) differ: "
                       r"transformer.latent_dim: run 64, res 128"):
        tcat2m_jax.load(copy)


def test_damaged_stage_names_the_stage_file_and_fix(copy):
    _truncate_files(copy / "mask" / "final" / "state")
    with pytest.raises(ValueError, match=r"mask stage: .*mask/final/state does not restore: "
                       r"its files are damaged.*run `tcat2m train-mask --workdir .* again to "
                       r"export it anew from its checkpoints"):
        tcat2m_jax.load(copy)


def test_cli_on_a_damaged_stage_is_one_line(copy, tmp_path, capsys):
    from tcat2m_jax import cli

    _truncate_files(copy / "vq" / "final" / "state")
    rc = cli.main(["generate", "walk", "--run", str(copy), "--length", "40", "--out",
                   str(tmp_path / "out")])
    lines = capsys.readouterr().err.splitlines()
    # The progress line ("[tcat2m] loading RUN ..."), then the error on one line, no traceback.
    assert rc == 2 and len(lines) == 2 and lines[0].startswith("[tcat2m] loading"), lines
    assert lines[1].startswith(f"tcat2m: error: vq stage: {copy}/vq/final/state does not "
                               "restore"), lines
    assert not (tmp_path / "out").exists()
