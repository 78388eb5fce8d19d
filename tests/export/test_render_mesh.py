"""A still picture of a mesh frame: the body is drawn, the rest is background, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from tcat2m_jax.export.render_mesh import render_mesh
from tcat2m_jax.motion.body_model import body_forward, load_body_model
from tests.motion._synthetic_body import write_tube_body


def test_renders_a_posed_tube_body(tmp_path):
    model = load_body_model(write_tube_body(tmp_path / "tube.npz"))
    verts, _ = body_forward(model, np.zeros(10), np.zeros((1, 24, 3)), np.zeros((1, 3)))
    path = render_mesh(np.asarray(verts[0]), model.faces, tmp_path / "m.png", size=(120, 160))
    image = np.asarray(Image.open(path))
    assert image.shape == (160, 120, 3)
    drawn = np.any(image != image[0, 0], axis=-1)
    assert 0.03 < drawn.mean() < 0.6  # a figure, not an empty or a filled frame
    with pytest.raises(ValueError, match=r"expected a \.png"):
        render_mesh(np.asarray(verts[0]), model.faces, tmp_path / "m.jpg")
