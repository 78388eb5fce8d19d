"""Synthetic dataset: procedural motions (physics-ish contracts), captions, the HumanML3D layout.

One small dataset (2 clips per category) is written once per module through the CLI
(`tcat2m data synth`), which also compiles the jitted feature extraction once for the module.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tcat2m_jax.data import synth_captions, synth_motions
from tcat2m_jax.data.synth_motions import CATEGORIES, generate_clip, mirror_joints
from tcat2m_jax.motion.skeleton import HUMANML3D

STANDING_PELVIS = 0.9  # metres: pelvis height of the rest pose is ~0.95


def _clip(category: str, seed: int = 0, **kw):
    return generate_clip(np.random.default_rng(seed), category, **kw)


# ---------------------------------------------------------------------------------------------
# Procedural motions (numpy only, fast)


def test_generator_is_deterministic_given_a_seed():
    a, b, c = _clip("walk", 3), _clip("walk", 3), _clip("walk", 4)
    np.testing.assert_array_equal(a.joints, b.joints)
    assert a.attributes == b.attributes
    assert a.joints.shape != c.joints.shape or not np.array_equal(a.joints, c.joints)


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_category_is_a_plausible_body_on_the_floor(category):
    for seed in range(2):
        clip = _clip(category, seed)
        j = clip.joints
        assert clip.category == category
        assert j.dtype == np.float32 and j.ndim == 3 and j.shape[1:] == (22, 3)
        # 2..9.8 s at 20 fps, plus one frame (features are one frame shorter).
        assert 41 <= len(j) <= 197
        assert np.isfinite(j).all()
        # Floor at y = 0: something touches it, nothing goes through it.
        assert j[..., 1].min() > -1e-5
        assert j[..., 1].min() < 1e-5
        # Rigid bones with HumanML3D's reference lengths, on every frame.
        parents = np.asarray(HUMANML3D.parents)
        lengths = np.linalg.norm(j[:, 1:] - j[:, parents[1:]], axis=-1)
        np.testing.assert_allclose(
            lengths, np.broadcast_to(HUMANML3D.reference_bone_lengths[1:], lengths.shape),
            atol=1e-5)


def test_walking_keeps_a_stance_foot_still_and_moves_the_root():
    feet = [7, 8, 10, 11]
    for seed in range(4):
        j = _clip("walk", seed).joints.astype(np.float64)
        height = j[:, feet, 1]
        # A foot is on the floor on every frame (min foot height ~0)...
        assert height.min(axis=1).max() < 1e-5
        # ... and on every frame some foot joint within 2 cm of the floor stays (nearly) still
        # until the next frame: the stance foot does not skate.
        slide = np.linalg.norm(np.diff(j[:, feet][..., [0, 2]], axis=0), axis=-1)  # [T-1, 4]
        still = np.where(height[:-1] < 0.02, slide, np.inf).min(axis=1)
        assert np.quantile(still, 0.9) < 0.002 and still.max() < 0.03, still.max()
        travel = np.linalg.norm(np.diff(j[:, 0, [0, 2]], axis=0), axis=-1).sum()
        assert travel > 1.0  # metres
        speed = travel / (len(j) / 20.0)
        assert 0.3 < speed < 2.0, speed  # m/s: a walk


def test_running_has_flight_phases():
    j = _clip("run", 0).joints
    feet_height = j[:, [7, 8, 10, 11], 1].min(axis=1)
    assert (feet_height > 0.01).mean() > 0.1  # both feet off the floor on some frames


def test_running_is_faster_than_walking():
    def speed(cat, seed):
        j = _clip(cat, seed).joints
        return np.linalg.norm(np.diff(j[:, 0, [0, 2]], axis=0), axis=-1).sum() / (len(j) / 20)

    assert min(speed("run", s) for s in range(3)) > max(speed("walk", s) for s in range(3))


def test_jumping_raises_the_pelvis_and_leaves_the_floor():
    for seed in range(3):
        j = _clip("jump", seed).joints
        feet_height = j[:, [7, 8, 10, 11], 1].min(axis=1)
        assert feet_height.max() > 0.05  # airborne
        assert j[:, 0, 1].max() > STANDING_PELVIS + 0.08
        assert j[:, 0, 1].min() < STANDING_PELVIS - 0.1  # crouches to take off


def test_sitting_lowers_the_pelvis_and_standing_up_raises_it():
    for seed in range(3):
        sit = _clip("sit_down", seed).joints[:, 0, 1]
        stand = _clip("stand_up", seed).joints[:, 0, 1]
        assert sit[0] > STANDING_PELVIS and sit[-1] < 0.6
        assert stand[0] < 0.6 and stand[-1] > STANDING_PELVIS


def test_squat_and_crawl_heights():
    for seed in range(3):
        assert _clip("squat", seed).joints[:, 0, 1].min() < STANDING_PELVIS - 0.2
        crawl = _clip("crawl", seed).joints
        assert crawl[:, 0, 1].max() < 0.65  # on hands and knees
        assert crawl[:, [20, 21], 1].min() < 0.02  # hands on the floor


def test_wave_raises_a_hand_above_the_shoulder_and_kick_lifts_a_foot():
    for seed in range(3):
        clip = _clip("wave", seed, mirror=False)
        j = clip.joints
        assert (j[:, 21, 1] - j[:, 17, 1]).max() > 0.1  # right wrist above right shoulder
        kick = _clip("kick", seed, mirror=False).joints
        assert kick[:, 11, 1].max() > 0.3 and kick[:, 10, 1].max() < 0.05  # right foot only


def test_mirroring_swaps_sides_of_the_joints_and_of_the_attributes():
    right = _clip("kick", 7, mirror=False)
    left = _clip("kick", 7, mirror=True)
    assert right.attributes["side"] == "right" and left.attributes["side"] == "left"
    # Same motion seen in a mirror, up to the left/right bone length asymmetry (< 1 cm) and the
    # random placement: compare the pose relative to the root.
    a = mirror_joints(right.joints) - mirror_joints(right.joints)[:, :1]
    b = left.joints - left.joints[:, :1]
    assert np.abs(a[..., 1] - b[..., 1]).max() < 0.02
    np.testing.assert_array_equal(mirror_joints(mirror_joints(right.joints)), right.joints)


def test_generate_clip_rejects_bad_arguments():
    with pytest.raises(ValueError, match="category: expected one of"):
        _clip("moonwalk")
    with pytest.raises(TypeError, match="rng: expected a numpy.random.Generator"):
        generate_clip(0, "walk")


# ---------------------------------------------------------------------------------------------
# Captions

_TAGS = {"VERB", "NOUN", "ADP", "DET", "ADV", "ADJ", "NUM", "PRON", "CCONJ", "AUX", "INTJ"}


@pytest.mark.parametrize("category", CATEGORIES)
def test_caption_lines_are_humanml3d_format(category):
    rng = np.random.default_rng(0)
    for seed in range(4):
        clip = _clip(category, seed)
        lines = synth_captions.caption_lines(rng, category, clip.attributes)
        assert len(lines) == 3 and len(set(lines)) == 3
        for line in lines:
            caption, tokens, start, end = line.split("#")
            assert (start, end) == ("0.0", "0.0")
            pairs = synth_captions.parse_tokens(line)
            assert len(pairs) == len(caption.rstrip(".").split())
            for word, tag in pairs:
                assert tag in _TAGS, line
                assert word == word.lower() and word.isalpha(), line
                if tag in ("VERB", "NOUN"):
                    # HumanML3D writes NOUN/VERB as lemmas: no inflected form may leak through.
                    assert synth_captions.lemma_of(word, tag) == word, line


def test_captions_follow_the_attributes():
    rng = np.random.default_rng(1)
    left = synth_captions.caption_lines(rng, "wave", {"side": "left"}, num=3)
    right = synth_captions.caption_lines(rng, "wave", {"side": "right"}, num=3)
    assert all("left" in line.split("#")[0] and "right" not in line for line in left)
    assert all("right" in line.split("#")[0] and "left" not in line for line in right)
    with pytest.raises(ValueError, match="category: expected one of"):
        synth_captions.caption_lines(rng, "moonwalk", {})


@pytest.mark.parametrize("category", CATEGORIES)
def test_caption_distribution_is_a_distribution_over_what_caption_lines_draws(category):
    """Exact: sums to 1; every drawn caption has its probability > 0; the share of 3000 draws
    that take the most likely caption is within 4.5 standard errors of its probability."""
    rng = np.random.default_rng(7)
    for seed in range(3):
        attrs = _clip(category, seed).attributes
        dist = synth_captions.caption_distribution(category, attrs)
        assert abs(sum(dist.values()) - 1.0) < 1e-9
        drawn = [synth_captions.caption_key(line) for _ in range(1000)
                 for line in synth_captions.caption_lines(rng, category, attrs, num=1)]
        assert all(dist.get(k, 0.0) > 0 for k in drawn)
        top, p = max(dist.items(), key=lambda kv: kv[1])
        share = np.mean([k == top for k in drawn])
        assert abs(share - p) <= 4.5 * np.sqrt(p * (1 - p) / len(drawn)), (top, share, p)


def test_caption_key_keeps_what_the_clip_decides():
    key = synth_captions.caption_key
    assert key("a man waves his left hand.#a/DET man/NOUN#0.0#0.0") == "waves their left hand"
    assert key("Someone runs fast#x#0.0#0.0") == key("the man runs fast.") == "runs fast"
    dist = synth_captions.caption_distribution("wave", {"side": "left"})
    assert dist["waves their left hand in the air"] > 0
    assert not any("right" in k for k in dist)
    with pytest.raises(ValueError, match="category: expected one of"):
        synth_captions.caption_distribution("moonwalk", {})


# ---------------------------------------------------------------------------------------------
# The written dataset (through the CLI)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tcat2m_jax import cli

    out = tmp_path_factory.mktemp("synth") / "ds"
    rc = cli.main(["data", "synth", "--out", str(out), "--clips-per-category", "2",
                   "--seed", "3"])
    assert rc == 0
    return out


def test_cli_writes_the_humanml3d_layout(dataset):
    ids = (dataset / "all.txt").read_text().split()
    assert len(ids) == 2 * len(CATEGORIES) and len(set(ids)) == len(ids)
    for name in ("Mean.npy", "Std.npy", "train.txt", "val.txt", "test.txt", "README.txt"):
        assert (dataset / name).is_file(), name
    categories = json.loads((dataset / "synth_categories.json").read_text())
    assert sorted(categories) == sorted(ids) and set(categories.values()) == set(CATEGORIES)
    for clip_id in ids:
        feats = np.load(dataset / "new_joint_vecs" / f"{clip_id}.npy")
        joints = np.load(dataset / "new_joints" / f"{clip_id}.npy")
        assert feats.dtype == np.float32 and joints.dtype == np.float32
        assert feats.shape[1] == 263 and 40 <= len(feats) <= 196
        assert joints.shape == (len(feats), 22, 3)
        assert np.isfinite(feats).all()
        lines = (dataset / "texts" / f"{clip_id}.txt").read_text().splitlines()
        assert len(lines) == 3 and all(line.count("#") == 3 for line in lines)


def test_splits_are_disjoint_cover_everything_and_are_stratified(dataset):
    splits = {k: (dataset / f"{k}.txt").read_text().split() for k in ("train", "val", "test")}
    allids = set((dataset / "all.txt").read_text().split())
    assert set().union(*splits.values()) == allids
    assert sum(len(v) for v in splits.values()) == len(allids)
    categories = json.loads((dataset / "synth_categories.json").read_text())
    assert {categories[i] for i in splits["train"]} == set(CATEGORIES)


def test_stratified_split_fractions():
    from tcat2m_jax.data.synthetic import _stratified_split

    ids = {c: [f"{c}{i}" for i in range(20)] for c in ("a", "b")}
    splits = _stratified_split(ids, np.random.default_rng(0))
    assert [len(splits[k]) for k in ("train", "val", "test")] == [32, 4, 4]
    for k in splits:
        assert sum(i.startswith("a") for i in splits[k]) == len(splits[k]) // 2


def test_mean_std_are_humanml3d_group_statistics_of_the_train_split(dataset):
    from tcat2m_jax.data.synthetic import normalization_stats

    train = (dataset / "train.txt").read_text().split()
    data = np.concatenate([np.load(dataset / "new_joint_vecs" / f"{i}.npy") for i in train])
    mean, std = np.load(dataset / "Mean.npy"), np.load(dataset / "Std.npy")
    assert mean.shape == std.shape == (263,)
    np.testing.assert_allclose(mean, data.astype(np.float64).mean(0), rtol=1e-5, atol=1e-6)
    # Std: one value per feature group (HumanML3D's cal_mean_variance), the group's mean std.
    bounds = (0, 1, 3, 4, 67, 193, 259, 263)
    raw = data.astype(np.float64).std(0)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        np.testing.assert_allclose(std[a:b], raw[a:b].mean(), rtol=1e-5)
    m2, s2 = normalization_stats([data])
    np.testing.assert_allclose(m2, mean, rtol=1e-6)
    np.testing.assert_allclose(s2, std, rtol=1e-6)


def test_features_round_trip_to_the_written_joints(dataset):
    import jax

    from tcat2m_jax.motion import recover_from_ric

    ids = (dataset / "all.txt").read_text().split()
    feats = [np.load(dataset / "new_joint_vecs" / f"{i}.npy") for i in ids]
    joints = [np.load(dataset / "new_joints" / f"{i}.npy") for i in ids]
    # One batched call on zero-padded features (recovery is causal: padding only adds frames).
    batch = np.stack([np.pad(f, ((0, 196 - len(f)), (0, 0))) for f in feats])
    recovered = np.asarray(jax.jit(recover_from_ric, static_argnums=1)(batch, 22))
    for f, j, r in zip(feats, joints, recovered, strict=True):
        # new_joints is defined as recover_from_ric(new_joint_vecs), as in HumanML3D.
        np.testing.assert_allclose(r[: len(f)], j, atol=1e-5)


def _rigid_xz_error(src: np.ndarray, dst: np.ndarray) -> float:
    """Max error after the best rotation about y + translation taking `src` onto `dst`."""
    a, b = src.reshape(-1, 3).astype(np.float64), dst.reshape(-1, 3).astype(np.float64)
    a2, b2 = a[:, [0, 2]] - a[:, [0, 2]].mean(0), b[:, [0, 2]] - b[:, [0, 2]].mean(0)
    u, _, vt = np.linalg.svd(a2.T @ b2)
    xz = np.abs(a2 @ (u @ vt) - b2).max()
    y = np.abs(a[:, 1] - a[:, 1].min() - b[:, 1]).max()
    return max(xz, y)


@pytest.mark.parametrize("category", ["jump", "sit_down", "wave", "kick", "squat", "punch"])
def test_written_joints_are_the_procedural_motion(dataset, category):
    """extract_features -> recover_from_ric gives back the generated joints (canonicalised: feet
    on the floor, frame 0 at the origin facing +z) to 1e-4 m; the padding used to jit once does
    not change anything. Categories without large turns: HumanML3D's root angular velocity
    (asin of the half-angle step) flips sign on the one frame where the smoothed facing passes
    through -z (relative to frame 0), in the official pipeline as here, so clips turning through
    180 degrees (circles, about-turns) come back with that one-frame heading error."""
    from tcat2m_jax.data.synthetic import _feature_fns, _features_and_joints

    clip = _clip(category, 11)
    feats, joints = _features_and_joints(clip.joints, *_feature_fns("humanml3d"))
    assert _rigid_xz_error(clip.joints[:-1], joints) < 1e-4


@pytest.mark.parametrize(("category", "seed"), [("walk", 5), ("turn", 1), ("run", 4)])
def test_turning_clips_match_up_to_the_heading_sign_flip(dataset, category, seed):
    """Clips turning through 180 degrees: the features' root angular velocity (asin of the
    half-angle quaternion step, HumanML3D's formula) changes sign for one frame where the
    smoothed facing passes through -z. Up to that frame the reconstruction is exact; after it the
    recovered heading is off by twice that step, as it would be in HumanML3D itself."""
    from tcat2m_jax.data.synthetic import _feature_fns, _features_and_joints

    clip = _clip(category, seed)
    feats, joints = _features_and_joints(clip.joints, *_feature_fns("humanml3d"))
    rv = feats[:, 0]
    flips = [i for i in range(1, len(rv) - 1) if abs(rv[i]) > 0.01
             and np.sign(rv[i]) != np.sign(rv[i - 1]) and np.sign(rv[i]) != np.sign(rv[i + 1])]
    stop = flips[0] if flips else len(rv)
    assert stop > 10
    assert _rigid_xz_error(clip.joints[:stop], joints[:stop]) < 1e-4


def test_writing_is_deterministic_and_replaces_an_earlier_dataset_when_asked(tmp_path):
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    cats = ("walk", "wave")
    a = write_synthetic_dataset(tmp_path / "a", clips_per_category=1, seed=5, categories=cats)
    write_synthetic_dataset(tmp_path / "b", clips_per_category=3, seed=5, categories=cats)
    with pytest.raises(FileExistsError, match="holds a synthetic dataset already; pass "
                                              "--overwrite"):
        write_synthetic_dataset(tmp_path / "b", clips_per_category=1, seed=5, categories=cats)
    b = write_synthetic_dataset(tmp_path / "b", clips_per_category=1, seed=5, categories=cats,
                                overwrite=True)
    assert a["clips"] == b["clips"] == 2 and a["frames"] == b["frames"]
    assert set(a) >= {"path", "clips", "frames", "categories", "seconds", "splits"}
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*")
                   if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*")
                     if p.is_file())
    assert files == files_b  # the 3-per-category leftovers are gone
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_attributes_are_drawn_again_from_the_seed_and_checked_against_the_captions(dataset):
    """The caption attributes of a written clip, from its seed and size alone; another seed's
    captions do not match and the file is named."""
    from tcat2m_jax.data.synthetic import regenerate_attributes

    ids = (dataset / "all.txt").read_text().split()
    got = regenerate_attributes(dataset, ids, seed=3, clips_per_category=2)
    categories = json.loads((dataset / "synth_categories.json").read_text())
    assert sorted(got) == sorted(ids) and all(got[i][0] == categories[i] for i in ids)
    for i in ids:
        dist = synth_captions.caption_distribution(*got[i])
        for line in (dataset / "texts" / f"{i}.txt").read_text().splitlines():
            assert dist[synth_captions.caption_key(line)] > 0
    with pytest.raises(ValueError, match=r"texts/\d{6}\.txt: not the captions of clip"):
        regenerate_attributes(dataset, ids, seed=4, clips_per_category=2)
    with pytest.raises(ValueError, match="are not clips of a 12 x 2 synthetic dataset"):
        regenerate_attributes(dataset, ["999999"], seed=3, clips_per_category=2)


def test_bad_arguments_give_clear_errors(tmp_path, capsys):
    from tcat2m_jax import cli
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    with pytest.raises(ValueError, match="clips_per_category: expected an integer >= 1"):
        write_synthetic_dataset(tmp_path / "x", clips_per_category=0)
    with pytest.raises(ValueError, match="categories: expected a non-empty subset"):
        write_synthetic_dataset(tmp_path / "x", categories=("moonwalk",))
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "thesis.tex").write_text("precious")
    assert cli.main(["data", "synth", "--out", str(busy), "--clips-per-category", "1"]) == 2
    assert "refusing to write into it" in capsys.readouterr().err
    assert (busy / "thesis.tex").read_text() == "precious"


def test_to_kit_maps_the_body_to_kit_joints_in_millimetres():
    from tcat2m_jax.data.synth_motions import to_kit
    from tcat2m_jax.motion.skeleton import KIT

    j = _clip("walk", 0, fps=12.5).joints
    k = to_kit(j)
    assert k.shape == (len(j), 21, 3) and k.dtype == np.float32
    np.testing.assert_allclose(k[:, 0], 1000 * j[:, 0], rtol=1e-6)  # root = pelvis, in mm
    parents = np.asarray(KIT.parents)
    lengths = np.linalg.norm(k[:, 1:] - k[:, parents[1:]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), rtol=1e-4)
    # KIT's right foot is joints 11-15 and its left 16-20 (kcb_feet), right arm 5-7.
    assert np.allclose(k[:, 15], 1000 * j[:, 11]) and np.allclose(k[:, 20], 1000 * j[:, 10])
    assert np.allclose(k[:, 7], 1000 * j[:, 21])
    with pytest.raises(ValueError, match=r"joints: expected shape \[T, 22, 3\]"):
        to_kit(k)


def test_kit_dataset(tmp_path):
    from tcat2m_jax import cli

    out = tmp_path / "kit"
    assert cli.main(["data", "synth", "--out", str(out), "--clips-per-category", "1",
                     "--dataset", "kit"]) == 0
    ids = (out / "all.txt").read_text().split()
    assert len(ids) == len(CATEGORIES)
    for clip_id in ids:
        feats = np.load(out / "new_joint_vecs" / f"{clip_id}.npy")
        joints = np.load(out / "new_joints" / f"{clip_id}.npy")
        # 2..9.8 s at 12.5 fps, inside KIT's [24, 200) length filter.
        assert feats.shape[1] == 251 and 24 <= len(feats) <= 123
        assert joints.shape == (len(feats), 21, 3) and np.isfinite(feats).all()
        assert 1200 < joints[0, :, 1].max() - joints[0, :, 1].min() < 1900 or \
            json.loads((out / "synth_categories.json").read_text())[clip_id] in (
                "crawl", "stand_up")  # millimetres: a standing body is 1.2-1.9 m tall
    assert np.load(out / "Std.npy").shape == (251,)


def test_module_constants():
    assert len(CATEGORIES) >= 12
    assert synth_motions.MIN_SECONDS == 2.0 and synth_motions.MAX_SECONDS == 9.8
