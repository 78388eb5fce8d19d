"""Stick-figure rendering: frames, GIF and MP4 files, both skeletons, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from tcat2m_jax.data.synth_motions import generate_clip
from tcat2m_jax.export.render import render_animation, render_frames


@pytest.fixture(scope="module")
def walk():
    return generate_clip(np.random.default_rng(0), "walk", mirror=False).joints[:12]


def test_frames_have_the_requested_shape_and_change_over_time(walk):
    frames = render_frames(walk, size=(96, 64), title="a person walks")
    assert frames.dtype == np.uint8 and frames.shape == (12, 64, 96, 3)
    diffs = [np.abs(frames[i + 1].astype(int) - frames[i]).sum() for i in range(11)]
    assert min(diffs) > 0  # every frame differs from the previous one
    # Something besides the background is drawn, in both limb colours (left blue, right red).
    f = frames[0].astype(int)
    blue = (f[..., 2] > 150) & (f[..., 0] < 80)
    red = (f[..., 0] > 150) & (f[..., 2] < 100)
    assert blue.sum() > 5 and red.sum() > 5


def test_gif_opens_with_pillow_and_has_every_frame(walk, tmp_path):
    path = render_animation(walk, tmp_path / "walk.gif", fps=20, size=(64, 64))
    with Image.open(path) as im:
        assert im.n_frames == len(walk)
        assert im.size == (64, 64)
        assert im.info["duration"] == 50  # ms per frame at 20 fps
        im.seek(0)
        first = np.asarray(im.convert("RGB")).copy()
        im.seek(len(walk) - 1)
        last = np.asarray(im.convert("RGB")).copy()
    assert not np.array_equal(first, last)


# imageio-ffmpeg runs the ffmpeg binary in a subprocess (fork + exec, no Python in the child).
@pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")
def test_mp4_reads_back_with_imageio(walk, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v2 as imageio

    path = render_animation(walk, tmp_path / "walk.mp4", fps=20, size=(64, 48))
    reader = imageio.get_reader(path)
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == len(walk) and frames[0].shape == (48, 64, 3)


def test_kit_skeleton_renders(tmp_path):
    from tcat2m_jax.motion.skeleton import KIT

    # A KIT-shaped figure in millimetres: 21 joints standing, swaying over 5 frames.
    rng = np.random.default_rng(0)
    rest = np.zeros((21, 3))
    for j, p in enumerate(KIT.parents):
        if p >= 0:
            rest[j] = rest[p] + np.asarray(KIT.raw_offsets[j]) * 150.0
    rest[:, 1] -= rest[:, 1].min()
    joints = rest[None] + rng.normal(0, 5.0, size=(5, 21, 3)) + np.arange(5)[:, None, None] * 30
    frames = render_frames(joints, skeleton="kit", size=(48, 48))
    assert frames.shape == (5, 48, 48, 3)
    assert render_animation(joints, tmp_path / "kit.gif", skeleton="kit", size=(48, 48)).exists()


def test_bad_input_gives_clear_errors(walk, tmp_path):
    with pytest.raises(ValueError, match=r"joints: expected shape \[T, 22, 3\]"):
        render_frames(walk[:, :21])
    with pytest.raises(ValueError, match=r"joints: expected shape \[T, 21, 3\]"):
        render_frames(walk, skeleton="kit")
    with pytest.raises(ValueError, match="joints: expected shape"):
        render_frames(walk[0])
    with pytest.raises(ValueError, match="NaN"):
        render_frames(np.full_like(walk, np.nan))
    with pytest.raises(ValueError, match="skeleton name: expected one of"):
        render_frames(walk, skeleton="smplx")
    with pytest.raises(ValueError, match=r"path: expected a \.gif or \.mp4"):
        render_animation(walk, tmp_path / "walk.avi")
    with pytest.raises(ValueError, match=r"fps: expected frames per second in \(0, 1000\]"):
        render_animation(walk, tmp_path / "walk.gif", fps=0)
    with pytest.raises(ValueError, match="size: expected"):
        render_frames(walk, size=(4, 4))


def test_cli_render(walk, tmp_path, capsys):
    from tcat2m_jax import cli

    src = tmp_path / "joints.npy"
    np.save(src, walk)
    out = tmp_path / "anim.gif"
    assert cli.main(["render", str(src), "--out", str(out), "--fps", "10", "--size", "48"]) == 0
    with Image.open(out) as im:
        assert im.n_frames == len(walk) and im.info["duration"] == 100
    assert cli.main(["render", str(tmp_path / "missing.npy"), "--out", str(out)]) == 2
    assert "missing.npy" in capsys.readouterr().err


def test_png_strip_holds_evenly_spaced_frames_of_the_animation(walk, tmp_path):
    from tcat2m_jax.export.render import render_strip

    frames = render_frames(walk, size=(40, 32))
    path = render_strip(walk, tmp_path / "walk.png", count=4, size=(40, 32))
    with Image.open(path) as im:
        strip = np.asarray(im.convert("RGB"))
    assert strip.shape == (32, 4 * 40, 3)
    picked = np.linspace(0, len(walk) - 1, 4).round().astype(int)
    for k, i in enumerate(picked):  # the first and the last frame included, in order
        np.testing.assert_array_equal(strip[:, 40 * k:40 * (k + 1)], frames[i])
    with pytest.raises(ValueError, match="path: expected a .png file name"):
        render_strip(walk, tmp_path / "walk.gif")
    with pytest.raises(ValueError, match="count: expected an integer >= 1, got 0"):
        render_strip(walk, tmp_path / "walk.png", count=0)


def test_cli_mp4_without_the_video_extra_is_one_line(walk, tmp_path, capsys, monkeypatch):
    import importlib.util

    from tcat2m_jax import cli

    src = tmp_path / "walk.npy"
    np.save(src, walk)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "imageio_ffmpeg" else real(name, *a))
    assert cli.main(["render", str(src), "--out", str(tmp_path / "walk.mp4")]) == 2
    err = capsys.readouterr().err
    assert err == ("tcat2m: error: --out: writing .mp4 needs the video extra "
                   '(pip install "tcat2m-jax[video]"); or write a .gif\n')
    assert not (tmp_path / "walk.mp4").exists()
