"""Text conditioning works: after a short tiny-config training on the synthetic dataset, the
codes generated for a prompt are closer to the codes of that prompt's action category than to
those of the other categories (issue 6, "checked by").

Distance: total variation between base-layer code histograms (generated samples vs the training
clips of each category), on the session's shared tiny run (`tests/_shared_run.py`: 200 steps
per stage, 6 clips per action). With 12 categories chance is 1/12; the tiny run reaches about
7/12 on this machine (see the closing note), the test asks for at least 4/12 and for the own
category to be closer than the average other category on average.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _hist(codes: np.ndarray, k: int) -> np.ndarray:
    c = codes[codes >= 0]
    h = np.bincount(c, minlength=k).astype(np.float64)
    return h / max(h.sum(), 1.0)


@pytest.fixture(scope="module")
def trained(tiny_run):
    return tiny_run["data"], tiny_run["workdir"]


def test_generated_codes_are_closest_to_the_prompts_category(trained):
    import tcat2m_jax
    from tcat2m_jax.data.dataset import MotionDataset
    from tcat2m_jax.train.token_cache import TokenSet

    data, workdir = trained
    pipe = tcat2m_jax.load(workdir)
    truth = json.loads((data / "synth_categories.json").read_text())
    ds = MotionDataset.load(data, pipe.config.data, "train")
    (cache,) = sorted((workdir / "cache").glob("tokens-train-*.npz"))
    tokens = TokenSet.load(cache)
    assert len(tokens) == len(ds)
    cats = np.asarray([truth[c.source_id] for c in ds.clips])
    names = sorted(set(cats))
    k = pipe.num_codes
    ref = {n: _hist(tokens.codes[cats == n][..., 0], k) for n in names}
    caption = {}
    for clip, cat in zip(ds.clips, cats, strict=True):
        caption.setdefault(cat, clip.captions[0].text)

    correct, margins = 0, []
    for name in names:
        m = pipe.generate([caption[name]] * 4, [120] * 4, seed=0)
        h = _hist(m.codes[..., 0], k)
        dist = {n: 0.5 * np.abs(h - r).sum() for n, r in ref.items()}
        correct += min(dist, key=dist.get) == name
        others = np.mean([d for n, d in dist.items() if n != name])
        margins.append(others - dist[name])
    assert correct >= 4, f"only {correct}/{len(names)} prompts closest to their own category"
    assert np.mean(margins) > 0
